"""The H-infinity formation controller (eqs. 2, 6, 7), its coupling graphs J(t) (eq. 3) and the
paper's metrics (e(t), Phi of eq. 12, the index of eq. 13), on a tiny Euler loop of the single
integrator and end to end through the platform loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mjformation.controllers.hinf import HinfController
from mjformation.controllers.hinf_index import (
    df1_check,
    disagreement,
    formation_error,
    hinf_index,
    hinf_metrics,
    index_series,
)
from mjformation.controllers.potentials import PhiParams, phi
from mjformation.core.errors import ScenarioError
from mjformation.core.types import AgentModel, ControlSetup, Observation, RefSample
from mjformation.core.validation import ParamError
from mjformation.formation.graphs import (
    GraphSpecError,
    RangeGraph,
    coupling_matrix,
    make_graph,
    paper_matrices,
)
from mjformation.geometry.point import PointObstacle

S = np.sqrt(2.0) / 2.0
DIAMOND = np.array([[-S, 0.0], [0.0, S], [S, 0.0], [0.0, -S]])  # A12 = (s, s), A13 = (2s, 0), ...
PAPER_START = np.array([(-1.2, -1.1), (-2.0, 3.8), (5.3, 2.0), (4.2, 2.0)])
SCENES = Path(__file__).resolve().parents[1] / "scenes"
SWITCHING = {"kind": "switching", "graphs": ["ring", "complete"], "period": 3.0}


def _model(n: int, dim: int = 2, dt: float = 0.002, bound: float = 100.0) -> AgentModel:
    return AgentModel("single_integrator", dim, n, dt, np.eye(1), np.eye(1) * dt, bound, bound,
                      0.15)


def _ref(offsets: np.ndarray, centre=None, velocity=None) -> RefSample:
    n, d = offsets.shape
    c = np.zeros(d) if centre is None else np.asarray(centre, float)
    v = np.zeros(d) if velocity is None else np.asarray(velocity, float)
    return RefSample(c + offsets, np.tile(v, (n, 1)), np.zeros((n, d)), c, v, offsets)


def _controller(params: dict, n: int, obstacles=(), dt: float = 0.002, steps: int = 100,
                dim: int = 2, bound: float = 100.0) -> HinfController:
    c = HinfController(params)
    ref = _ref(np.zeros((n, dim)))
    c.reset(ControlSetup(_model(n, dim, dt, bound), tuple(obstacles), lambda k: ref, steps, 0))
    return c


def _euler(c: HinfController, x0: np.ndarray, ref: RefSample, dt: float, steps: int,
           obstacles=()) -> np.ndarray:
    """x_{k+1} = x_k + dt u_k: the linear single-integrator plant. Returns (steps+1, N, d)."""
    xs = [np.array(x0, float)]
    z = np.zeros_like(xs[0])
    for k in range(steps):
        u = c(Observation(k, k * dt, xs[-1], z, ref, obstacles=obstacles)).u
        xs.append(xs[-1] + dt * u)
    return np.array(xs)


# ----------------------------------------------------------------------------- controller
def test_command_is_eq2_with_eq7():
    """u_i = f + sum_j J_ij x_j + sum_{j != i} phi(e_ij) e_ij, e_ij = x_j - x_i - A_ij."""
    rng = np.random.default_rng(0)
    n = 5
    W = rng.uniform(0.0, 0.5, (n, n))
    W = np.triu(W, 1) + np.triu(W, 1).T
    offs = rng.normal(0.0, 1.0, (n, 2))
    x = offs + rng.normal(0.0, 0.3, (n, 2))
    p = PhiParams(8.1, 0.31, 0.69, 0.3)
    c = _controller({"coupling": {"kind": "explicit", "matrix": W.tolist()}, "drift": "paper"}, n)
    t = 1.3
    u = c(Observation(0, t, x, np.zeros_like(x), _ref(offs))).u
    J = coupling_matrix(W)
    expect = np.zeros_like(x)
    for i in range(n):
        expect[i] = np.diag([-0.1, 0.1]) @ x[i] + [np.cos(0.4 * t), np.sin(0.25 * t)]
        for j in range(n):
            expect[i] += J[i, j] * x[j]
            if j != i:
                e = x[j] - x[i] - (offs[j] - offs[i])
                expect[i] += phi(e @ e, p) * e
    np.testing.assert_allclose(u, expect, rtol=1e-10, atol=1e-12)


def test_reference_drift_third_term_and_obstacle_weight():
    rng = np.random.default_rng(1)
    offs = rng.normal(0.0, 1.0, (3, 2))
    x = offs + rng.normal(0.0, 0.2, (3, 2))
    ref = RefSample(offs + [1.0, 2.0], np.array([[0.5, 0.1]] * 3), np.zeros((3, 2)),
                    np.array([1.0, 2.0]), np.array([0.4, 0.0]), offs)
    pt = PointObstacle("p", [1.5, 2.5])
    params = {"tracking_gain": 0.7, "S_t": 0.4, "xi": 0.1, "s": 0.5, "C": 2.0, "rho": 0.3,
              "delta": 5.0}
    c = _controller(params, 3, obstacles=[pt])
    t = 2.0
    u = c(Observation(0, t, x, np.zeros_like(x), ref, obstacles=[pt])).u
    p = PhiParams(8.1, 0.31, 0.69, 0.3, 0.4, 0.1, 0.5)
    expect = ref.velocities + 0.7 * (ref.positions - x)
    for i in range(3):
        for j in range(3):
            if j != i:
                e = x[j] - x[i] - (offs[j] - offs[i])
                expect[i] += phi(e @ e, p, t) * e
        r = x[i] - pt.center
        expect[i] += 2.0 * 0.3 * r / np.linalg.norm(r) ** 3
    np.testing.assert_allclose(u, expect, rtol=1e-10)
    c2 = _controller({"feedforward": "centre"}, 3)
    u2 = c2(Observation(0, 0.0, offs, np.zeros_like(x), ref)).u  # x = offsets: e = 0
    np.testing.assert_allclose(u2, ref.centre_velocity + 1.0 * (ref.positions - offs))


def test_sparse_range_graph_matches_dense_complete_graph():
    rng = np.random.default_rng(2)
    n = 12
    offs = rng.normal(0.0, 1.0, (n, 2))
    x = offs + rng.normal(0.0, 0.3, (n, 2))
    dense = _controller({"coupling": {"kind": "complete", "weight": 0.2}}, n)
    sparse = _controller({"coupling": {"kind": "range", "range": 1e6, "weight": 0.2},
                          "formation_pairs": "coupling", "check_sampling": False}, n)
    assert sparse.sparse and not dense.sparse
    obs = Observation(0, 0.0, x, np.zeros_like(x), _ref(offs))
    np.testing.assert_allclose(sparse(obs).u, dense(obs).u, rtol=1e-10, atol=1e-12)
    # and with an interaction mask and inactive agents
    mask = (rng.uniform(size=(n, n)) > 0.4).astype(float)
    mask = np.triu(mask, 1) + np.triu(mask, 1).T
    act = rng.uniform(size=n) > 0.2
    obs = Observation(0, 0.0, x, np.zeros_like(x), _ref(offs), active=act, neighbours=mask)
    np.testing.assert_allclose(sparse(obs).u, dense(obs).u, rtol=1e-10, atol=1e-12)


def test_mask_and_dismissed_agents():
    offs = DIAMOND
    x = offs + np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0], [0.0, -0.1]])
    ref = _ref(offs, velocity=[0.3, 0.0])
    c = _controller({"coupling": "complete"}, 4)
    mask = np.zeros((4, 4))
    mask[0, 1] = mask[1, 0] = 1.0  # only agents 0 and 1 interact
    u = c(Observation(0, 0.0, x, np.zeros_like(x), ref, neighbours=mask)).u
    track = ref.velocities + (ref.positions - x)
    np.testing.assert_allclose(u[2:], track[2:])  # no pair terms for 2, 3
    assert not np.allclose(u[:2], track[:2])
    act = np.array([True, True, False, False])
    u = c(Observation(1, 0.0, x, np.zeros_like(x), ref, active=act)).u
    np.testing.assert_allclose(u[2:], np.tile(ref.centre_velocity, (2, 1)))  # follow
    stop = _controller({"dismissed": "stop"}, 4)
    u = stop(Observation(0, 0.0, x, np.zeros_like(x), ref, active=act)).u
    np.testing.assert_allclose(u[2:], 0.0)


def test_velocity_is_clipped_and_counted():
    c = _controller({"tracking_gain": 5.0}, 2, bound=0.5)
    offs = np.array([[-1.0, 0.0], [1.0, 0.0]])
    x = offs + [[3.0, -4.0], [0.0, 0.0]]
    u = c(Observation(0, 0.0, x, np.zeros_like(x), _ref(offs))).u
    assert np.abs(u).max() == pytest.approx(0.5)
    assert c.stats()["saturated_steps"] == 1


def test_params_are_validated():
    with pytest.raises(ParamError) as exc:
        HinfController({"S_a": 0.5, "L_a": 1.0})  # a = 0.5 < b = 7.67
    assert exc.value.field == "S_a" and "S_a/L_a^2 > S_r/L_r^2" in str(exc.value)
    with pytest.raises(ParamError) as exc:
        HinfController({"L_a": 0.2})  # L_a < L_r
    assert "L_a > L_r" in str(exc.value)
    with pytest.raises(ParamError) as exc:
        HinfController({"coupling": {"kind": "ring", "wieght": 1}})
    assert exc.value.field == "coupling" and "wieght" in str(exc.value)
    for bad in ({"drift": "wind"}, {"delta": 0.0}, {"rho": -1.0}, {"formation_pairs": "x"},
                {"index_disturbance": "unit"}, {"cutoff": "soft"}):
        with pytest.raises(ParamError):
            HinfController(bad)
    HinfController({})  # the paper's values are fine


def test_loader_reports_bad_hinf_params_with_key_path():
    from mjformation.scenario.load import load_scenario

    with pytest.raises(ScenarioError) as exc:
        load_scenario(SCENES / "hinf_example1.yaml", ["hinf.S_r=20.0"])
    assert exc.value.key == "hinf.S_a" and "constraint (5)" in str(exc.value)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(SCENES / "hinf_example1.yaml", ["hinf.rhoo=1"])
    assert exc.value.key == "hinf.rhoo"


def test_sampling_check_refuses_an_unstable_control_period():
    with pytest.raises(ScenarioError) as exc:
        _controller({}, 4, dt=0.01)  # 4 * 76.6 1/s * 0.01 s > 2
    assert exc.value.key == "sim.control_period" and "unstable" in str(exc.value)
    _controller({"check_sampling": False}, 4, dt=0.01)
    c = _controller({"coupling": SWITCHING, "drift": "paper"}, 4)
    lam, _ = c.sampling_rate_bound()
    assert lam == pytest.approx(4 * 76.62053 + 2 * 0.9 + 0.1, rel=1e-3)


def test_df1_paper_example_1_without_obstacles_converges():
    """Example 1 (paper drift, J switching ring/complete, the paper's phi): Phi -> 0."""
    dt = 0.002
    c = _controller({"drift": "paper", "coupling": SWITCHING}, 4, dt=dt, steps=3000)
    xs = _euler(c, PAPER_START, _ref(DIAMOND), dt, 3000)
    ph = disagreement(xs, np.broadcast_to(DIAMOND, xs.shape))
    check = df1_check(np.arange(len(xs)) * dt, ph, tol=0.01)
    assert check["converged"], check
    assert ph[-1] < 1e-4 * ph[0]
    # the consensus coupling shrinks the square a little: e(t) slightly negative
    e = formation_error(xs[-1:], DIAMOND[None])
    assert -0.05 < e[0] < 0.0
    st = c.stats()
    assert st["phi_max"] == pytest.approx(76.6205, rel=1e-4)
    assert st["rho_min_last"] > 70.0  # phi near its maximum once formed: the bound of eq. (8)


def test_discrete_loop_rings_beyond_the_sampling_bound():
    """The same example with dt * lambda > 2 does not settle (why reset checks it)."""
    dt = 0.01
    c = _controller({"drift": "paper", "coupling": SWITCHING, "check_sampling": False}, 4,
                    dt=dt, steps=800)
    xs = _euler(c, PAPER_START, _ref(DIAMOND), dt, 800)
    ph = disagreement(xs, np.broadcast_to(DIAMOND, xs.shape))
    assert ph[-1] > 1e-3


def test_point_obstacle_keeps_the_agent_away():
    """A single agent tracking a reference straight through a point obstacle stops short of it."""
    pt = PointObstacle("p", [2.0, 0.0])
    dt = 0.002
    c = _controller({"rho": 0.5, "delta": 3.0}, 1, obstacles=[pt], dt=dt, steps=4000)
    z = np.zeros((1, 2))
    x = np.array([[0.0, 0.0]])
    closest = np.inf
    for k in range(4000):
        t = k * dt
        ref = RefSample(np.array([[0.5 * t, 0.0]]), np.array([[0.5, 0.0]]), z, np.array([0.5 * t,
                        0.0]), np.array([0.5, 0.0]), z)
        x = x + dt * c(Observation(k, t, x, z, ref, obstacles=[pt])).u
        closest = min(closest, float(np.linalg.norm(x[0] - pt.center)))
    assert 0.1 < closest < 1.0
    assert c.stats()["w_max"] > 1.0


def test_unit_field_of_the_index_is_the_applied_field_per_unit_charge():
    """hat_w of the exogenous reading of (13): rho = 1 and no cut-off. With every agent within
    delta of a point obstacle the applied w is rho hat_w, so w_sq = rho^2 hat_w_sq per step;
    beyond delta w is 0 but hat_w is not. The batched / adaptive evaluation after the run
    equals the per-step field."""
    from mjformation.core.config import ObstacleConfig
    from mjformation.scenario.obstacles import obstacles_from_configs

    pt = PointObstacle("p", [2.0, 0.3])
    rho, steps, dt = 0.4, 600, 0.002
    c = _controller({"rho": rho, "delta": 50.0}, 4, obstacles=[pt], dt=dt, steps=steps)
    ref = _ref(DIAMOND, velocity=[0.5, 0.0])
    xs = _euler(c, DIAMOND, ref, dt, steps, obstacles=[pt])
    unit = c.unit_field_sq(xs)
    np.testing.assert_allclose(c.stats()["w_sq"], rho**2 * unit, rtol=1e-12)
    d = xs[:-1] - pt.center
    hat = (d / np.linalg.norm(d, axis=-1, keepdims=True) ** 3)
    np.testing.assert_allclose(unit, (hat**2).sum((1, 2)), rtol=1e-12)
    near = _controller({"rho": rho, "delta": 0.5}, 4, obstacles=[pt], dt=dt, steps=steps)
    _euler(near, DIAMOND, ref, dt, steps, obstacles=[pt])
    assert near.stats()["w_sq"].max() == 0.0 and near.unit_field_sq(xs).min() > 0.0
    # a bulky obstacle (2,000 boundary charges): the adaptive evaluation (every 8th step,
    # refined where the midpoint test fails) matches every step
    box = obstacles_from_configs([ObstacleConfig(kind="box", name="b", center=(3.0, 1.4),
                                                 half_sizes=(1.0, 0.3))], 2)
    cb = _controller({"rho": rho, "delta": 3.0, "boundary_points": 2000}, 4, obstacles=box,
                     dt=dt, steps=steps)
    xb = _euler(cb, DIAMOND, ref, dt, steps, obstacles=box)
    exact = cb.unit_field_sq(xb, exact_pairs=10**12)
    fast = cb.unit_field_sq(xb, exact_pairs=0)
    np.testing.assert_allclose(fast, exact, rtol=5e-3)
    assert abs(fast.sum() - exact.sum()) < 1e-4 * exact.sum()


def test_large_swarm_with_communication_range():
    from mjformation.formation.shapes import _grid

    n = 400
    offs = _grid(n, 1.0, 20)
    rng = np.random.default_rng(3)
    x = offs + rng.normal(0.0, 0.05, offs.shape)
    c = _controller({"coupling": {"kind": "range", "range": 1.5, "weight": 0.1},
                     "formation_pairs": "coupling", "check_sampling": False}, n)
    u = c(Observation(0, 0.0, x, np.zeros_like(x), _ref(offs))).u
    assert u.shape == (n, 2) and np.all(np.isfinite(u))
    # the formation term pulls back towards the shape: e . u < 0 in aggregate
    assert np.sum((x - offs - (x - offs).mean(0)) * (u - u.mean(0))) < 0


# ----------------------------------------------------------------------------- graphs
def test_paper_coupling_matrices():
    J1, J2 = paper_matrices(4)
    np.testing.assert_allclose(J1, [[-0.6, 0.3, 0, 0.3], [0.3, -0.6, 0.3, 0],
                                    [0, 0.3, -0.6, 0.3], [0.3, 0, 0.3, -0.6]])
    np.testing.assert_allclose(J2, 0.3 * np.ones((4, 4)) - 1.2 * np.eye(4))
    for J in (J1, J2):  # eq. (3): rows sum to zero, symmetric
        np.testing.assert_allclose(J.sum(1), 0.0, atol=1e-15)
        np.testing.assert_allclose(J, J.T)


def test_switching_and_explicit_graphs():
    g = make_graph({"kind": "switching", "graphs": ["ring", "complete"], "switch_times": [2, 5]},
                   4)
    assert [g.index(t) for t in (0.0, 1.9, 2.0, 4.9, 5.0, 9.0)] == [0, 0, 1, 1, 0, 0]
    np.testing.assert_allclose(g.matrix(3.0), paper_matrices(4)[1])
    p = make_graph({"kind": "switching", "graphs": ["none", "ring"], "period": 1.5}, 3)
    assert [p.index(t) for t in (0.0, 1.4, 1.5, 3.1)] == [0, 0, 1, 0]
    J = paper_matrices(4)[0]
    e = make_graph({"kind": "explicit", "matrix": J.tolist()}, 4)
    np.testing.assert_allclose(e.matrix(0.0), J)
    with pytest.raises(GraphSpecError, match="symmetric"):
        make_graph({"kind": "explicit", "matrix": [[0, 1], [0, 0]]}, 2)
    with pytest.raises(GraphSpecError, match="eq. 3"):
        make_graph({"kind": "explicit", "matrix": [[1, 1], [1, 1]]}, 2)
    with pytest.raises(GraphSpecError, match="2 x 2"):
        make_graph({"kind": "explicit", "matrix": J.tolist()}, 2)
    with pytest.raises(GraphSpecError) as exc:
        make_graph({"kind": "switching", "graphs": ["ring", {"kind": "star"}], "period": 1}, 3)
    assert exc.value.path == "graphs.1.kind"


def test_range_graph_links_break_and_fail():
    x = np.array([[0.0, 0.0], [1.0, 0.0], [2.5, 0.0], [2.5, 0.9]])
    g = make_graph({"kind": "range", "range": 1.2}, 4)
    assert sorted(g.links(0.0, x).pairs()) == [(0, 1), (2, 3)]
    x2 = x.copy()
    x2[1, 0] = 1.3  # 0-1 now beyond the range: the link breaks
    assert sorted(g.links(0.0, x2).pairs()) == [(2, 3)]
    h = RangeGraph(4, 1.2, break_range=1.5)  # hysteresis: a live link survives to 1.5
    h.links(0.0, x)
    assert (0, 1) in h.links(0.0, x2).pairs()
    x3 = x.copy()
    x3[1, 0] = 1.6
    assert (0, 1) not in h.links(0.0, x3).pairs()
    k = make_graph({"kind": "knn", "k": 1}, 4)
    assert sorted(k.links(0.0, x).pairs()) == [(0, 1), (2, 3)]
    # 2 nearest, symmetrised with "or", within range 2: (0, 2) at 2.5 is out of range
    k = make_graph({"kind": "knn", "k": 2, "range": 2.0}, 4)
    assert sorted(k.links(0.0, x).pairs()) == [(0, 1), (1, 2), (1, 3), (2, 3)]
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 10, (300, 2))
    f = RangeGraph(300, 2.0, failure=0.5, seed=1)
    full = RangeGraph(300, 2.0).links(0.0, pts).count
    kept = [f.links(0.0, pts).count for _ in range(20)]
    assert 0.4 * full < np.mean(kept) < 0.6 * full


# ----------------------------------------------------------------------------- index
def test_disagreement_formation_error_and_index():
    rng = np.random.default_rng(4)
    T, n = 6, 4
    pos = rng.normal(0.0, 1.0, (T, n, 2))
    ref = rng.normal(0.0, 1.0, (T, n, 2))
    ph = disagreement(pos, ref)
    e = formation_error(pos, ref)
    for k in range(T):
        s_phi = s_e = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                X, A = pos[k, j] - pos[k, i], ref[k, j] - ref[k, i]
                s_phi += np.sum((X - A) ** 2)
                s_e += np.linalg.norm(X) - np.linalg.norm(A)
        assert ph[k] == pytest.approx(s_phi / n)
        assert e[k] == pytest.approx(s_e)
    act = np.ones((T, n), bool)
    act[:, 3] = False
    np.testing.assert_allclose(disagreement(pos, ref, act), disagreement(pos[:, :3], ref[:, :3])
                               * 3 / 4)
    t = np.arange(T) * 0.5
    w_sq = np.full(T - 1, 2.0)
    idx = hinf_index(t, ph, w_sq, 0.5, n, alpha=1.0, beta=3.0)
    assert idx["phi_integral"] == pytest.approx(np.trapezoid(ph, t))
    assert idx["initial_term"] == pytest.approx(2.0 * ph[0])  # (1/N) sum over all i, j
    assert idx["disturbance_term"] == pytest.approx(3.0 * 2.0 * 0.5 * (T - 1) / n)
    assert idx["index"] == pytest.approx(idx["phi_integral"] / idx["denominator"])
    series = index_series(t, ph, w_sq, 0.5, n, alpha=1.0, beta=3.0)
    assert series[-1] == pytest.approx(idx["index"]) and series[0] == 0.0
    from types import SimpleNamespace

    traj = SimpleNamespace(t=t, positions=pos, ref_positions=ref, active=None, dt=0.5)
    w_unit = np.full(T - 1, 5.0)
    top = hinf_metrics(traj, {"w_sq": w_sq, "w_unit_sq": w_unit, "rho_min": 0.5}, alpha=1.0,
                       beta=3.0, disturbance="applied")
    m = top["hinf"]
    assert m["index"] == pytest.approx(idx["index"]) and m["rho_min"] == 0.5
    assert top["hinf_index"] == m["index"] and top["rho_min"] == 0.5  # the table columns
    exo = hinf_index(t, ph, w_unit, 0.5, n, alpha=1.0, beta=3.0)
    assert m["index_applied"] == pytest.approx(idx["index"])
    assert m["index_exogenous"] == pytest.approx(exo["index"])
    assert m["index_terms"]["w_unit_energy"] == pytest.approx(5.0 * 0.5 * (T - 1))
    m2 = hinf_metrics(traj, {"w_sq": w_sq, "w_unit_sq": w_unit}, beta=3.0)["hinf"]
    assert m2["index_reading"] == "exogenous" and m2["index"] == pytest.approx(exo["index"])
    assert m2["index_terms"]["denominator"] == pytest.approx(exo["denominator"])
    with pytest.raises(ValueError):
        hinf_metrics(traj, None, disturbance="unit")
    assert m["disagreement"]["initial"] == pytest.approx(ph[0])
    assert m["paper_formation_error"]["final"] == pytest.approx(e[-1])
    d = df1_check(t, np.array([1.0, 0.5, 0.02, 0.005, 0.002, 0.001]), tol=0.01)
    assert d["converged"] and d["settling_time"] == pytest.approx(1.5)


# ----------------------------------------------------------------------------- end to end
def test_all_hinf_scenes_load():
    from mjformation.scenario.load import load_scenario

    files = sorted(SCENES.glob("hinf_*.yaml"))
    assert len(files) >= 5
    for f in files:
        sc = load_scenario(f)
        assert sc.controller == "hinf" and sc.agents.dynamics == "single_integrator"


@pytest.mark.parametrize("plant", ["linear", "mujoco"])
def test_example1_without_obstacles_converges(plant):
    """DF1 on both plants: from the paper's starts, without obstacles, the formation error ends
    under 1 % of its initial value (MuJoCo: velocity actuators with kv = 2000, a 0.5 ms lag)."""
    from mjformation.api import run
    from mjformation.scenario.load import load_scenario

    sc = load_scenario(SCENES / "hinf_example1.yaml",
                       ["obstacles=[]", "hinf.drift=reference", "sim.duration=6.0"])
    m = run(sc, plant=plant).metrics
    fe = m["formation_error"]
    assert fe["final"] < 0.01 * fe["initial"], fe
    assert m["hinf"]["df1"]["converged"]
    assert m["contacts"]["agent_agent"] == 0
    # the paper's own drift: the shape converges (DF1) while the group moves away; e(t) (the
    # paper's Fig. 4 error) ends under 1 % of its initial value too
    sc = load_scenario(SCENES / "hinf_example1.yaml", ["obstacles=[]", "sim.duration=6.0"])
    m = run(sc, plant=plant).metrics
    h = m["hinf"]
    assert h["df1"]["converged"] and h["disagreement"]["final"] < 1e-3
    e = h["paper_formation_error"]
    assert abs(e["final"]) < 0.01 * abs(e["initial"]), e
    assert h["index_terms"]["w_energy"] == 0.0 and h["index_terms"]["w_unit_energy"] == 0.0


def test_example1_with_obstacles_reports_the_index():
    from mjformation.api import run
    from mjformation.scenario.load import load_scenario

    sc = load_scenario(SCENES / "hinf_example1.yaml")
    m = run(sc, plant="linear").metrics["hinf"]
    assert m["index_terms"]["w_energy"] > 0.0
    assert 0.0 < m["index"] < 1.0
    assert m["rho_min_last"] > 70.0


def _trench_run(plant: str):
    from mjformation.api import run
    from mjformation.scenario.load import load_scenario
    from mjformation.scenario.obstacles import obstacles_from_configs

    sc = load_scenario(SCENES / "hinf_example3.yaml")
    walls = obstacles_from_configs(sc.obstacles, 2)
    return sc, walls, run(sc, plant=plant)


def _check_trench(sc, walls, r) -> None:
    """square -> line before the trench, line -> square after it, every agent through the gap."""
    tr, m = r.trajectory, r.metrics
    cfg = sc.obstacles[0]
    x_in = cfg.center[0] - cfg.wall_length / 2  # the walls span x in [x_in, x_out]
    x_out = cfg.center[0] + cfg.wall_length / 2
    half_gap = cfg.gap / 2
    ev = [e for e in tr.events if not e.get("deferred")]
    assert [(e["label"], e["from"], e["to"]) for e in ev] == [
        ("transform 1", "square", "line"), ("transform 2", "line", "square")], ev
    at_line = tr.positions[ev[0]["step"]]
    assert at_line[:, 0].max() < x_in - 1.0  # sensed ahead, not on arrival
    at_square = tr.positions[ev[1]["step"]]
    assert at_square[:, 0].min() > x_out  # restored only once all are past the walls
    # while the line is in the trench the slots are the line's, the square's in front of it
    assert str(tr.modes[ev[0]["step"] + 1]) == "line" and str(tr.modes[-1]) == "square"
    # every agent passes the gap: at some step inside the walls' x-span with its body within
    # the free width (|y| < gap/2 - radius)
    p = tr.positions
    inside = (p[..., 0] > x_in) & (p[..., 0] < x_out)
    in_gap = inside & (np.abs(p[..., 1] - cfg.center[1]) < half_gap - sc.agents.radius)
    assert np.all(in_gap.any(axis=0)), in_gap.any(axis=0)
    assert np.all(np.abs(p[..., 1][inside]) < half_gap)  # never beside the gap within the walls
    assert m["contacts"]["agent_obstacle"] == 0 and m["min_obstacle_clearance"] > 0.05
    assert m["hinf"]["disagreement"]["final"] < 1e-3  # the square is back
    assert {o.name for o in walls} == {"trench_left", "trench_right"}


def test_trench_line_before_square_after_through_the_gap():
    _check_trench(*_trench_run("linear"))


@pytest.mark.slow
def test_trench_on_the_mujoco_plant():
    _check_trench(*_trench_run("mujoco"))


@pytest.mark.slow
@pytest.mark.parametrize("scene", sorted(p.name for p in SCENES.glob("hinf_*.yaml")))
@pytest.mark.parametrize("plant", ["linear", "mujoco"])
def test_hinf_scenes_run_without_contacts(scene, plant):
    from mjformation.api import run
    from mjformation.scenario.load import load_scenario

    r = run(load_scenario(SCENES / scene), plant=plant)
    m = r.metrics
    assert m["termination"] == "completed"
    assert m["min_obstacle_clearance"] is None or m["min_obstacle_clearance"] > 0.0
    assert m["contacts"]["agent_obstacle"] == 0 and m["contacts"]["agent_agent"] == 0
    assert m["hinf"]["disagreement"]["final"] < 1e-2


def test_df1_for_an_assembled_start_is_relative_to_the_peak():
    t = np.arange(6.0)
    # starts assembled (round-off Phi), is disturbed, settles back: converged
    d = df1_check(t, np.array([1e-30, 0.5, 1.0, 0.1, 0.004, 0.001]), tol=0.01)
    assert d["converged"] and d["final_ratio"] == pytest.approx(0.001)
    assert d["settling_time"] == 4.0
    # disturbed and not settled: not converged, ratio finite
    d = df1_check(t, np.array([1e-30, 0.5, 1.0, 0.8, 0.6, 0.5]), tol=0.01)
    assert not d["converged"] and d["final_ratio"] == pytest.approx(0.5)
