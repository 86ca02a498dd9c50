"""Per-control-step time of the optimisation controllers (medians and ratios; no asserts).

Cases (targets from the project brief):
  * 5 agents, thesis wave, many obstacles (scenes/wave_many.yaml on the linear plant, 200
    steps, closed loop): MPC h=10 (<= 1 ms), MPC h=1 (<= 0.2 ms), CLF-CBF (<= 0.1 ms),
    LQR (<= 0.01 ms); the time is one whole controller call (linearisation, rows, OSQP update
    and solve, checks). Each case runs ``REPEATS`` times; printed: the median over repeats
    of the per-run median wall time per step, its range over repeats, and the same for the
    thread CPU time (``time.thread_time``: less sensitive to other processes on a shared VM);
    for the MPC also the hard solves answered from the previous step's active set without
    OSQP (``active set``), by the exact active-set refinement after OSQP's failed polishing
    (``refined``) and by the interior-point backup;
  * the same QPs written in cvxpy: one ``Variable`` z, sparse ``Parameter`` s with our exact
    sparsity pattern for A (equality, one-sided and two-sided rows), our P, ``Parameter`` q
    and bounds; OSQP backend, eps_abs = eps_rel = 1e-5, warm start, polishing off; solved at
    the states of our closed loop, timed per ``Problem.solve`` with the parameter assignment
    (our row computation excluded, which favours cvxpy); ratio = cvxpy / ours, target >= 15x
    for MPC h=10 and CLF-CBF. Our single-phase solve at cvxpy's exact settings is printed too;
  * CLF-CBF with agent-agent barriers for 20, 50 and 100 agents (grid formation through a
    field of spheres and boxes, dt = 0.1; 100 agents <= 10 ms).

Run: ``.venv/bin/python bench/bench_controllers.py [--repeats R] [--quick]`` (needs the
``bench`` extra for cvxpy; without it the cvxpy column is skipped).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from mjformation.controllers import make_controller
from mjformation.controllers.thesis.plant import ThesisPlant
from mjformation.core.dynamics import agent_model
from mjformation.core.types import ControlSetup, Observation
from mjformation.formation.reference import make_reference
from mjformation.scenario.initial import initial_state
from mjformation.scenario.load import load_scenario, load_scenario_dict
from mjformation.scenario.obstacles import obstacles_from_configs

ROOT = Path(__file__).resolve().parents[1]
EPS = 1e-5

try:
    import cvxpy as cp
except ImportError:  # the bench extra is optional
    cp = None


class Loop:
    """A compact closed loop on the exact linear model that times each controller call."""

    def __init__(self, scenario):
        self.sc = scenario
        self.dt = scenario.sim.control_period
        self.model = agent_model(scenario.agents, self.dt)
        self.obstacles = tuple(obstacles_from_configs(scenario.obstacles, scenario.agents.dim))
        self.p0, self.v0 = initial_state(scenario)
        self.reference = make_reference(scenario, self.p0)

    def setup(self, model=None):
        return ControlSetup(model=model or self.model, obstacles=self.obstacles,
                            preview=lambda k: self.reference.at_step(k, self.dt),
                            n_steps=self.sc.sim.steps, seed=0, scenario=self.sc,
                            time_unit=self.reference.time_unit)

    def run(self, ctrl, steps=None, hook=None):
        """(wall times, cpu times, statuses, iterations) per step."""
        ctrl.reset(self.setup())
        m = ctrl.thesis_plant_model(self.model) if isinstance(ctrl, ThesisPlant) else self.model
        (a00, a01), (a10, a11) = m.A_axis
        b0, b1 = m.B_axis[:, 0]
        p, v = self.p0.copy(), self.v0.copy()
        wall, cpu, statuses, iters = [], [], [], []
        for k in range(steps or self.sc.sim.steps):
            obs = Observation(k, k * self.dt, p, v, self.reference.at_step(k, self.dt),
                              self.obstacles)
            c0, t0 = time.thread_time(), time.perf_counter()
            cmd = ctrl(obs)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            statuses.append(cmd.info.status)
            iters.append(cmd.info.iterations)
            if hook is not None:
                hook(ctrl, obs, cmd)
            p, v = a00 * p + a01 * v + b0 * cmd.u, a10 * p + a11 * v + b1 * cmd.u
        return wall, cpu, statuses, iters


# ---------------------------------------------------------------- cvxpy twin
class CvxTwin:
    """Our QP (QpMatrices: P, q, A, l, u) in cvxpy with the same variables and rows: sparse
    Parameters with our pattern for the equality, lower-only, upper-only and two-sided rows
    (classified from the first QP: l = u, u = inf, l = -inf and the rest), our P, Parameter q
    and bounds (an inactive row's infinite bound becomes -1e6, cvxpy parameters are finite)."""

    def __init__(self, qp):
        l, u = qp.l, qp.u
        self.eq = np.isfinite(l) & (l == u)
        self.lo = ~self.eq & ~np.isfinite(u)
        self.hi = ~self.eq & ~self.lo & ~np.isfinite(l)
        self.two = ~(self.eq | self.lo | self.hi)
        n = qp.A.shape[1]
        self.z = cp.Variable(n)
        self.q = cp.Parameter(n)
        P = qp.P.toarray()
        P = P + np.triu(P, 1).T
        cons, self.blocks = [], []
        for mask, kind in ((self.eq, "eq"), (self.lo, "lo"), (self.hi, "hi"), (self.two, "2")):
            if not mask.any():
                continue
            sub = qp.A[mask].tocoo()
            Ap = cp.Parameter(sub.shape, sparsity=(sub.row, sub.col))
            lo = cp.Parameter(int(mask.sum()))
            hi = cp.Parameter(int(mask.sum())) if kind == "2" else None
            expr = Ap @ self.z
            if kind == "eq":
                cons.append(expr == lo)
            elif kind == "lo":
                cons.append(expr >= lo)
            elif kind == "hi":
                cons.append(expr <= lo)
            else:
                cons += [expr >= lo, expr <= hi]
            self.blocks.append((mask, kind, Ap, lo, hi))
        obj = 0.5 * cp.quad_form(self.z, P, assume_PSD=True) + self.q @ self.z
        self.prob = cp.Problem(cp.Minimize(obj), cons)
        assert self.prob.is_dpp()

    def solve(self, qp) -> float:
        t0 = time.perf_counter()
        self.q.value = qp.q
        for mask, kind, Ap, lo, hi in self.blocks:
            Ap.value_sparse = qp.A[mask].tocoo()
            if kind == "hi":
                lo.value = np.minimum(qp.u[mask], 1e6)
            else:
                lo.value = np.maximum(qp.l[mask], -1e6)
            if hi is not None:
                hi.value = np.minimum(qp.u[mask], 1e6)
        self.prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=EPS, eps_rel=EPS,
                        max_iter=4000, polish=False, adaptive_rho=True)
        return time.perf_counter() - t0


# ---------------------------------------------------------------- helpers
def med(xs) -> float:
    return statistics.median(xs[2:] if len(xs) > 4 else xs)


def fmt_ms(x: float) -> str:
    return f"{x * 1e3:8.4f}"


def calibration() -> str:
    a = np.random.default_rng(0).random(64)
    t0 = time.perf_counter()
    for _ in range(20000):
        np.subtract(a, 1.0)
    small = (time.perf_counter() - t0) / 20000
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"machine: {os.cpu_count()} cores, load average {load:.2f}; a small numpy op "
            f"(64-element subtract) {small * 1e6:.2f} us")


def wave_many():
    return load_scenario(ROOT / "scenes" / "wave_many.yaml", ["sim.plant=linear"])


def grid_scene(n: int):
    cols = int(np.ceil(np.sqrt(n)))
    obstacles = []
    rng = np.random.default_rng(0)
    for k in range(8):
        c = [float(rng.uniform(4, 20)), float(rng.uniform(-6, 6) + 1.5 * cols / 2)]
        if k % 2:
            obstacles.append({"kind": "sphere", "name": f"s{k}", "center": c, "radius": 0.8})
        else:
            obstacles.append({"kind": "box", "name": f"b{k}", "center": c,
                              "half_sizes": [0.6, 0.9], "euler_deg": [0, 0, 30.0 * k]})
    return load_scenario_dict({
        "name": f"grid{n}", "render": {"enabled": False},
        "sim": {"control_period": 0.1, "steps": 120, "plant": "linear"},
        "agents": {"count": n, "dim": 2, "radius": 0.25, "max_input": 8.0,
                   "max_velocity": 3.0, "initial": {"kind": "slots"}},
        "formation": {"shape": "grid", "spacing": 1.5, "columns": cols},
        "reference": {"kind": "straight", "start": [-4.0 - 1.5 * cols, 0.0],
                      "velocity": [1.5, 0.0]},
        "obstacles": obstacles})


def timed_cases(loop: Loop, cases: list, repeats: int) -> dict:
    """Per case: median over repeats of the per-run median wall / cpu time per step. The
    repeats are interleaved across the cases (run 1 of every case, then run 2, ...), so a
    burst of load on the shared machine spreads over all of them instead of one."""
    runs: dict = {label: [] for label, *_ in cases}
    for _ in range(repeats):
        for label, name, prm, _target in cases:
            ctrl = make_controller(name, prm)
            wall, cpu, st, it = loop.run(ctrl)
            qp = getattr(ctrl, "qp_hard", None)  # MPC: steps refined / sent to the backup
            extra = ((qp.refined, qp.backup_solves, ctrl.active_set_hits) if qp is not None
                     else None)
            runs[label].append((med(wall), med(cpu), st, it, extra))
    out = {}
    for label, rs in runs.items():
        walls = [r[0] for r in rs]
        cpus = [r[1] for r in rs]
        st, its = rs[-1][2], rs[-1][3]
        out[label] = {"wall": statistics.median(walls), "wall_lo": min(walls),
                      "wall_hi": max(walls), "cpu": statistics.median(cpus),
                      "bad": sum(s not in ("solved", "analytic") for s in st),
                      "iters": float(np.median(its)), "iters90": float(np.percentile(its, 90)),
                      "qp": rs[-1][4]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="one repeat, no large teams")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    print(calibration())
    print(f"== 5 agents, thesis wave, many obstacles (linear plant, 200 steps, closed loop; "
          f"{repeats} interleaved runs: median [min - max] of the per-run medians)")
    loop = Loop(wave_many())
    cases = [("MPC h=10", "mpc", {"horizon": 10}, 1e-3),
             ("MPC h=1", "mpc", {"horizon": 1}, 0.2e-3),
             ("CLF-CBF", "clf_cbf", {}, 0.1e-3),
             ("LQR", "lqr", {}, 0.01e-3),
             ("MPC h=10, single phase (cvxpy's settings)", "mpc",
              {"horizon": 10, "coarse_eps": 0.0}, None),
             ("MPC h=1, single phase (cvxpy's settings)", "mpc",
              {"horizon": 1, "coarse_eps": 0.0}, None),
             ("CLF-CBF, single phase (cvxpy's settings)", "clf_cbf", {"coarse_eps": 0.0},
              None)]
    results = timed_cases(loop, cases, repeats)
    for label, name, _prm, target in cases:
        r = results[label]
        out = (f"{label:44s} wall {fmt_ms(r['wall'])} ms [{fmt_ms(r['wall_lo'])} -"
               f"{fmt_ms(r['wall_hi'])}]  cpu {fmt_ms(r['cpu'])} ms")
        if target is not None:
            out += f"  target {target * 1e3:6.3f} ms (x{r['wall'] / target:5.2f})"
        if name != "lqr":
            out += f"  iters med {r['iters']:.0f} p90 {r['iters90']:.0f}"
        if r["qp"] is not None:
            out += f"  active set {r['qp'][2]} refined {r['qp'][0]} backup {r['qp'][1]}"
        print(out + f"  non-solved {r['bad']}")

    if cp is None:
        print("cvxpy not installed (pip install -e '.[bench]'): cvxpy comparison skipped")
    else:
        print(f"== the same QPs in cvxpy {cp.__version__} (OSQP backend, eps {EPS:g}, warm "
              f"start, polish off), at the states of our closed loop")
        for label, name, prm in (("MPC h=10", "mpc", {"horizon": 10}),
                                 ("MPC h=1", "mpc", {"horizon": 1}),
                                 ("CLF-CBF", "clf_cbf", {})):
            twin: dict = {}
            times: list[float] = []

            def hook(ctrl, obs, cmd, twin=twin, times=times, name=name):
                if name == "mpc":
                    lay = ctrl.hard
                    qp = lay.matrices(lay.q)
                else:
                    lay = ctrl.layout
                    vals = lay.values(np.asarray(obs.positions), np.asarray(obs.velocities),
                                      obs.reference, obs.reference.velocities)
                    qp = lay.matrices(vals)
                if "t" not in twin:
                    twin["t"] = CvxTwin(qp)
                times.append(twin["t"].solve(qp))

            loop.run(make_controller(name, prm), hook=hook)
            c = med(times)
            ours = results[label]["wall"]
            single = results[f"{label}, single phase (cvxpy's settings)"]["wall"]
            print(f"cvxpy {label:38s} {fmt_ms(c)} ms per solve; ratio cvxpy / ours "
                  f"{c / ours:6.1f} (single phase {c / single:5.1f})")

    if args.quick:
        return
    print("== CLF-CBF with agent-agent barriers, grid formation through 8 obstacles, dt 0.1")
    for n, target in ((20, None), (50, None), (100, 10e-3)):
        loop_n = Loop(grid_scene(n))
        ctrl = make_controller("clf_cbf", {})
        wall, cpu, st, it = loop_n.run(ctrl)
        pairs = ctrl.layout.pairs.count if ctrl.layout is not None else 0
        bad = sum(s != "solved" for s in st)
        out = (f"CLF-CBF {n:3d} agents{'':27s} wall {fmt_ms(med(wall))} ms  "
               f"cpu {fmt_ms(med(cpu))} ms")
        if target is not None:
            out += f"  target {target * 1e3:6.3f} ms (x{med(wall) / target:5.2f})"
        print(out + f"  (pairs in pattern {pairs}, rebuilds {ctrl.rebuilds}, "
              f"non-solved {bad}, iters med {np.median(it):.0f})")


if __name__ == "__main__":
    main()
