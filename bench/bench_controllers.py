"""Per-control-step time of the optimisation controllers (medians and ratios; no asserts).

Cases (targets from the project brief):
  * 5 agents, thesis wave, many obstacles (scenes/wave_many.yaml on the linear plant, 200
    steps, closed loop): MPC h=10 (<= 1 ms), MPC h=1 (<= 0.2 ms), CLF-CBF (<= 0.1 ms),
    LQR (<= 0.01 ms); the time is the wall time of one controller call (everything it does:
    broad phase, rows, OSQP update and solve, checks);
  * the same QPs written in cvxpy (Parameters, DPP, OSQP backend, the same tolerances),
    solved at the same states along the closed loop, timed per ``Problem.solve`` (parameter
    assignment included, the row computation excluded, which favours cvxpy); ratio = cvxpy /
    ours (target >= 15x for MPC h=10 and CLF-CBF); printed with both our two-phase default
    and our single-phase solve at cvxpy's exact OSQP settings;
  * CLF-CBF with agent-agent barriers for 20, 50 and 100 agents (grid formation through a
    field of spheres and boxes, dt = 0.1; 100 agents <= 10 ms).

Run: ``.venv/bin/python bench/bench_controllers.py`` (needs the ``bench`` extra for cvxpy;
without it the cvxpy column is skipped).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from mjformation.controllers import make_controller
from mjformation.controllers.base import ControlSetup, Observation
from mjformation.dynamics import agent_model
from mjformation.formation.reference import make_reference
from mjformation.geometry import obstacles_from_configs
from mjformation.scenario.initial import initial_state
from mjformation.scenario.load import load_scenario, load_scenario_dict

ROOT = Path(__file__).resolve().parents[1]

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
        ctrl.reset(self.setup())
        m = ctrl.linear_model(self.model)
        (a00, a01), (a10, a11) = m.A_axis
        b0, b1 = m.B_axis[:, 0]
        p, v = self.p0.copy(), self.v0.copy()
        times, statuses = [], []
        for k in range(steps or self.sc.sim.steps):
            obs = Observation(k, k * self.dt, p, v, self.reference.at_step(k, self.dt),
                              self.obstacles)
            t0 = time.perf_counter()
            cmd = ctrl(obs)
            times.append(time.perf_counter() - t0)
            statuses.append(cmd.info.status)
            if hook is not None:
                hook(ctrl, obs, cmd)
            p, v = a00 * p + a01 * v + b0 * cmd.u, a10 * p + a11 * v + b1 * cmd.u
        return times, statuses


# ---------------------------------------------------------------- cvxpy twins
class CvxClfCbf:
    """The CLF-CBF stage-0 QP in cvxpy: min |u - u_nom|^2 + p_s s^2 s.t. g'u - s <= c,
    lo <= u <= hi, G u >= b (the barrier rows, dense Parameter)."""

    def __init__(self, lay):
        nu, m0 = lay.nu, lay.m0
        self.lay = lay
        self.u, self.s = cp.Variable(nu), cp.Variable()
        self.unom = cp.Parameter(nu)
        self.g, self.c = cp.Parameter(nu), cp.Parameter()
        self.lo, self.hi = cp.Parameter(nu), cp.Parameter(nu)
        self.G = cp.Parameter((m0 - 1 - nu, nu))
        self.b = cp.Parameter(m0 - 1 - nu)
        obj = cp.sum_squares(self.u - self.unom) + lay.params.clf_slack_weight * cp.square(self.s)
        cons = [self.g @ self.u - self.s <= self.c, self.u >= self.lo, self.u <= self.hi,
                self.G @ self.u >= self.b]
        self.prob = cp.Problem(cp.Minimize(obj), cons)
        assert self.prob.is_dpp()

    def solve(self, vals, eps):
        qp = self.lay.matrices(vals)
        A = qp.A.toarray()
        nu = self.lay.nu
        t0 = time.perf_counter()
        self.unom.value = vals.u_nom.ravel()
        self.g.value = A[0, :nu]
        self.c.value = float(qp.u[0])
        self.lo.value, self.hi.value = qp.l[1: nu + 1], qp.u[1: nu + 1]
        self.G.value = A[nu + 1:, :nu]
        self.b.value = np.maximum(qp.l[nu + 1:], -1e6)  # inactive rows: far-away bound
        self.prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=eps, eps_rel=eps,
                        max_iter=4000, polish=False, adaptive_rho=True)
        return time.perf_counter() - t0, self.u.value


class CvxMpc:
    """The MPC hard QP in cvxpy (absolute coordinates): X (h+1, N n), U (h, N d),
    dynamics with the constant block matrices, box and velocity bounds, half-space rows
    G_j p_j >= b_j per step (dense Parameters)."""

    def __init__(self, lay, model):
        h, N, d = lay.h, lay.N, lay.d
        n = 2 * d
        self.lay = lay
        A, B = model.stacked_matrices  # (N n, N n), (N n, N d)
        self.X = cp.Variable((h + 1, N * n))
        self.U = cp.Variable((h, N * d))
        self.x0 = cp.Parameter(N * n)
        self.R = cp.Parameter((h + 1, N * n))
        self.a = cp.Parameter((h, N * d))
        self.vb = cp.Parameter((h, N * d))
        rows = N * lay.K + lay.M
        self.G = [cp.Parameter((max(rows, 1), N * d)) for _ in range(h)]
        self.b = [cp.Parameter(max(rows, 1)) for _ in range(h)]
        wq = np.tile(np.concatenate([np.full(d, lay.wp), np.full(d, lay.wv)]), N)
        pos = np.array([i * n + c for i in range(N) for c in range(d)])
        vel = pos + d
        cost = 0
        cons = [self.X[0] == self.x0]
        for j in range(h):
            cons.append(self.X[j + 1] == A @ self.X[j] + B @ self.U[j])
            cons += [cp.abs(self.U[j]) <= model.max_input,
                     cp.abs(self.X[j + 1][vel]) <= self.vb[j],
                     self.G[j] @ self.X[j + 1][pos] >= self.b[j]]
            cost += cp.sum(cp.multiply(wq, cp.square(self.X[j + 1] - self.R[j + 1])))
            cost += lay.wu * cp.sum_squares(self.U[j] - self.a[j])
        self.prob = cp.Problem(cp.Minimize(cost), cons)
        self.pos = pos
        assert self.prob.is_dpp()

    def solve(self, ctrl, obs, eps):
        lay = ctrl.hard
        h, N, d, K, M = lay.h, lay.N, lay.d, lay.K, lay.M
        rows = ctrl.last_rows
        t0 = time.perf_counter()
        self.x0.value = np.concatenate([obs.positions, obs.velocities], axis=1).ravel()
        self.R.value = lay.R.reshape(h + 1, -1)
        self.a.value = lay.a.reshape(h, -1)
        vb = lay.u[lay.row_v: lay.row_v + h * N * d].reshape(h, N, d) + lay.R[1:, :, d:]
        self.vb.value = vb.reshape(h, -1)
        for j in range(h):
            G = np.zeros((max(N * K + M, 1), N * d))
            b = np.full(max(N * K + M, 1), -1e6)
            if K:
                nrm, off, act = (rows["obstacle_normal"][j], rows["obstacle_offset"][j],
                                 rows["obstacle_active"][j])
                for i in range(N):
                    for s in range(K):
                        G[i * K + s, i * d:(i + 1) * d] = nrm[i, s]
                        if act[i, s]:
                            b[i * K + s] = off[i, s]
            if M:
                nrm, act = rows["pair_normal"][j], rows["pair_active"][j]
                for mm, (i, l) in enumerate(zip(lay.pairs.I, lay.pairs.J, strict=True)):
                    G[N * K + mm, i * d:(i + 1) * d] = nrm[mm]
                    G[N * K + mm, l * d:(l + 1) * d] = -nrm[mm]
                    if act[mm]:
                        b[N * K + mm] = lay.c_pair
            self.G[j].value, self.b[j].value = G, b
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=eps, eps_rel=eps,
                        max_iter=4000, polish=False, adaptive_rho=True)
        return time.perf_counter() - t0, t_build, self.U.value[0].reshape(N, d)


# ---------------------------------------------------------------- helpers
def med(xs) -> float:
    return statistics.median(xs[2:] if len(xs) > 4 else xs)


def line(name: str, seconds: float, target: float | None = None, extra: str = "") -> None:
    out = f"{name:<52s} {seconds * 1e3:9.4f} ms"
    if target is not None:
        out += f"   target {target * 1e3:7.3f} ms   x target {seconds / target:6.2f}"
    print(out + extra)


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


def main() -> None:
    print("== 5 agents, thesis wave, many obstacles (linear plant, 200 steps, closed loop)")
    loop = Loop(wave_many())
    eps = 1e-5
    results = {}
    cases = [("MPC h=10", "mpc", {"horizon": 10}, 1e-3),
             ("MPC h=1", "mpc", {"horizon": 1}, 0.2e-3),
             ("CLF-CBF", "clf_cbf", {}, 0.1e-3),
             ("LQR", "lqr", {}, 0.01e-3)]
    for label, name, prm, target in cases:
        times, st = loop.run(make_controller(name, prm))
        results[label] = med(times)
        bad = sum(s not in ("solved", "analytic") for s in st)
        line(label, results[label], target, f"   (non-solved steps: {bad})")
    for label, name, prm in (("MPC h=10, single phase", "mpc",
                              {"horizon": 10, "coarse_eps": 0.0}),
                             ("MPC h=1, single phase", "mpc", {"horizon": 1, "coarse_eps": 0.0}),
                             ("CLF-CBF, single phase", "clf_cbf", {"coarse_eps": 0.0})):
        times, _ = loop.run(make_controller(name, prm))
        results[label] = med(times)
        line(label, results[label])

    if cp is None:
        print("cvxpy not installed (pip install -e '.[bench]'): cvxpy comparison skipped")
    else:
        print(f"== the same QPs in cvxpy {cp.__version__} (OSQP backend, eps {eps:g}, "
              "warm start, polish off)")
        for label, h in (("MPC h=10", 10), ("MPC h=1", 1)):
            twin: dict = {}
            tc, tb, du = [], [], []

            def hook(ctrl, obs, cmd, twin=twin, tc=tc, tb=tb, du=du):
                if "m" not in twin:
                    twin["m"] = CvxMpc(ctrl.hard, ctrl.model)
                ts, tbuild, u = twin["m"].solve(ctrl, obs, eps)
                tc.append(ts)
                tb.append(tbuild)
                if cmd.info.status == "solved" and u is not None:
                    du.append(float(np.max(np.abs(u - cmd.u))))
            loop.run(make_controller("mpc", {"horizon": h}), hook=hook)
            c = med(tc)
            line(f"cvxpy {label} (solve)", c, extra=f"   + {med(tb) * 1e3:.3f} ms to fill "
                 f"parameters; ratio cvxpy/ours {c / results[label]:6.1f} (single phase "
                 f"{c / results[label + ', single phase']:5.1f}); max |du| "
                 f"{max(du) if du else float('nan'):.1e}")
        twin = {}
        tc, du = [], []

        def hook_clf(ctrl, obs, cmd):
            if "c" not in twin:
                twin["c"] = CvxClfCbf(ctrl.layout)
            vals = ctrl.layout.values(np.asarray(obs.positions), np.asarray(obs.velocities),
                                      obs.reference, obs.reference.velocities)
            ts, u = twin["c"].solve(vals, eps)
            tc.append(ts)
            if cmd.info.status == "solved" and u is not None:
                du.append(float(np.max(np.abs(u.reshape(cmd.u.shape) - cmd.u))))
        loop.run(make_controller("clf_cbf", {}), hook=hook_clf)
        c = med(tc)
        line("cvxpy CLF-CBF (parameters + solve)", c,
             extra=f"   ratio cvxpy/ours {c / results['CLF-CBF']:6.1f} (single phase "
                   f"{c / results['CLF-CBF, single phase']:5.1f}); max |du| "
                   f"{max(du) if du else float('nan'):.1e}")

    print("== CLF-CBF with agent-agent barriers, grid formation through 8 obstacles, dt 0.1")
    for n, target in ((20, None), (50, None), (100, 10e-3)):
        loop_n = Loop(grid_scene(n))
        ctrl = make_controller("clf_cbf", {})
        times, st = loop_n.run(ctrl)
        pairs = ctrl.layout.pairs.count if ctrl.layout is not None else 0
        bad = sum(s != "solved" for s in st)
        line(f"CLF-CBF {n} agents", med(times), target,
             f"   (pairs in pattern {pairs}, rebuilds {ctrl.rebuilds}, non-solved {bad})")


if __name__ == "__main__":
    main()
