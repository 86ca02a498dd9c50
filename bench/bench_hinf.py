"""Benchmark of the H-infinity controller step (median wall time per call).

Cases (targets from the project brief):
  * 4 agents, a box obstacle sampled with 2,000 boundary points (surface integral (26)),
    every agent within the sensing range of every point: target <= 0.1 ms;
  * 1,000 agents on a grid with a communication range (k-d tree neighbour search, links only
    between agents closer than the range; formation term over those links): target <= 10 ms;
  * for reference: 4 agents without obstacles, the obstacle field alone, 1,000 agents with a
    k-nearest graph and with a few spheres.

Run: ``.venv/bin/python bench/bench_hinf.py`` (prints medians and the ratio to the target).

``--plants``: instead, the kinematic (linear) plant against MuJoCo (velocity actuators, lag
m/kv) on example 1 and the trench (example 3), at the scenes' kv and at kv = 50 N s/m (a 20 ms
lag): the paper's measures, the clearance, contacts, the velocity tracking error |v - u| and the
largest path difference max_t max_i |p_mujoco - p_linear|, also with the agents matched as a
set per step, over the whole run and outside the mode transitions ("calm"; the table of
docs/hinf.md).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from mjformation.controllers.hinf import HinfController
from mjformation.core.types import AgentModel, ControlSetup, Observation, RefSample
from mjformation.formation.shapes import _grid
from mjformation.geometry import Box, Sphere


def median_time(fn, repeats: int, inner: int = 1) -> float:
    """Median over ``repeats`` of the mean time of ``inner`` calls [s]."""
    for _ in range(max(3, repeats // 20)):  # warm-up
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner)
    return statistics.median(out)


def setup(n: int, offsets: np.ndarray, positions: np.ndarray, params: dict, obstacles=(),
          dt: float = 0.002):
    d = offsets.shape[1]
    model = AgentModel("single_integrator", d, n, dt, np.eye(1), np.eye(1) * dt, 100.0, 100.0,
                       0.15)
    z = np.zeros((n, d))
    ref = RefSample(offsets.copy(), z, z, np.zeros(d), np.zeros(d), offsets)
    c = HinfController(params)
    c.reset(ControlSetup(model, tuple(obstacles), lambda k: ref, 10_000, 0))
    obs = Observation(0, 0.5, positions, z, ref, obstacles=tuple(obstacles))
    return c, obs


def report(name: str, seconds: float, target: float | None = None) -> None:
    line = f"{name:<62s} {seconds * 1e3:9.4f} ms"
    if target is not None:
        line += f"   target {target * 1e3:g} ms   ratio {seconds / target:5.2f}"
    print(line)


def main() -> None:
    s = np.sqrt(2) / 2
    diamond = np.array([[-s, 0.0], [0.0, s], [s, 0.0], [0.0, -s]])
    box = Box("rect", [0.2, 1.6], [0.5, 0.3])
    x4 = diamond + np.array([0.1, -0.05])
    c, obs = setup(4, diamond, x4, {"boundary_points": 2000,
                                    "coupling": {"kind": "switching",
                                                 "graphs": ["ring", "complete"], "period": 3}},
                   [box])
    k = len(c.field._sets[0])
    seen = np.linalg.norm(x4[:, None] - c.field._sets[0].points[None], axis=-1).max()
    assert seen < c.params.delta, "every agent should see every boundary point"
    report(f"4 agents + box, {k} boundary points (eq. 26), full step", median_time(
        lambda: c(obs), 400, 20), 1e-4)
    report("  of which the obstacle field w", median_time(
        lambda: c.field.field(x4, obs.obstacles), 400, 20))
    c0, obs0 = setup(4, diamond, x4, {})
    report("4 agents, no obstacles", median_time(lambda: c0(obs0), 400, 20))

    n = 1000
    offs = _grid(n, 1.0, 40)
    rng = np.random.default_rng(0)
    x = offs + rng.normal(0.0, 0.1, offs.shape)
    params = {"coupling": {"kind": "range", "range": 1.5, "weight": 0.2},
              "formation_pairs": "coupling", "check_sampling": False}
    c1, obs1 = setup(n, offs, x, params)
    links = c1.graph.links(0.0, x).count
    report(f"1000 agents, range 1.5 ({links} links), formation over links", median_time(
        lambda: c1(obs1), 40), 1e-2)
    c2, obs2 = setup(n, offs, x, {**params, "coupling": {"kind": "knn", "k": 6, "range": 2.0}})
    report("1000 agents, 6-nearest within 2.0", median_time(lambda: c2(obs2), 40), 1e-2)
    spheres = [Sphere(f"s{i}", [8.0 * i - 14.0, 0.5], 0.6) for i in range(4)]
    c3, obs3 = setup(n, offs, x, params, spheres)
    report("1000 agents, range 1.5, 4 discs x 1000 points", median_time(lambda: c3(obs3), 20),
           1e-2)


SCENES = Path(__file__).resolve().parents[1] / "scenes"


def matched_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max_t of max_i |a_i(t) - b_pi(i)(t)| under the best matching pi per step (T, N, d): the
    path difference of the agents as a set (a tie in a slot assignment may swap agents)."""
    from scipy.optimize import linear_sum_assignment

    worst = 0.0
    for x, y in zip(a, b, strict=True):
        cost = np.linalg.norm(x[:, None] - y[None], axis=-1)
        r, c = linear_sum_assignment(cost)
        worst = max(worst, float(cost[r, c].max()))
    return worst


def compare_plants() -> None:
    """Linear vs MuJoCo plant on example 1 and the trench (see the module docstring)."""
    from mjformation.api import run
    from mjformation.scenario.load import load_scenario

    cases = [("hinf_example1", []), ("hinf_example1", ["obstacles=[]"]), ("hinf_example3", [])]
    head = (f"{'scene':<22s} {'plant':<16s} {'Phi(T)':>9s} {'max Phi':>9s} {'e(T)':>9s} "
            f"{'I exo':>10s} {'I applied':>10s} {'clearance':>9s} {'contacts':>8s} "
            f"{'|v-u| mean':>10s} {'max |dp|':>9s} {'as sets':>9s} {'calm':>9s}  events")
    print(head)
    for scene, extra in cases:
        base = None
        sc0 = load_scenario(SCENES / f"{scene}.yaml", extra)
        kv = sc0.agents.velocity_gain
        blend = float((sc0.automaton or {}).get("transition_time", 0.0))
        for plant, ov in (("linear", []), (f"mujoco kv={kv:g}", []),
                          ("mujoco kv=50", ["agents.velocity_gain=50.0"])):
            sc = load_scenario(SCENES / f"{scene}.yaml", extra + ov)
            r = run(sc, plant="linear" if plant == "linear" else "mujoco")
            m, tr = r.metrics, r.trajectory
            h = m["hinf"]
            if base is None:
                base = tr
            dp = float(np.linalg.norm(tr.positions - base.positions, axis=-1).max())
            dp_set = matched_difference(tr.positions, base.positions)
            # outside the mode transitions (an event + the blend time + 1 s to settle), where a
            # tie in the nearest slot assignment can send agents to different slots
            calm = np.ones(len(tr.t), bool)
            for e in base.events:
                if not e.get("deferred"):
                    calm &= ~((tr.t >= e["t"]) & (tr.t < e["t"] + blend + 1.0))
            dp_calm = matched_difference(tr.positions[calm], base.positions[calm])
            lag = float(np.linalg.norm(tr.velocities[1:] - tr.commands, axis=-1).mean())
            ev = ", ".join(f"{e['label']} t={e['t']:.2f} x={tr.positions[e['step']].mean(0)[0]:.2f}"
                           for e in tr.events if not e.get("deferred"))
            clr = m["min_obstacle_clearance"]
            name = scene + (" (no obst.)" if extra else "")
            print(f"{name:<22s} {plant:<16s} {h['disagreement']['final']:9.3g} "
                  f"{h['disagreement']['max']:9.3g} {h['paper_formation_error']['final']:9.4f} "
                  f"{h['index'] or 0:10.4g} {h['index_applied'] or 0:10.4g} "
                  f"{'-' if clr is None else f'{clr:.4f}':>9s} "
                  f"{m['contacts']['agent_obstacle']:8d} {lag:10.3g} {dp:9.3g} {dp_set:9.3g} "
                  f"{dp_calm:9.3g}  {ev}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", action="store_true", help="compare the linear and MuJoCo plants")
    if ap.parse_args().plants:
        compare_plants()
    else:
        main()
