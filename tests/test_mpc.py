"""Sparse MPC: the QP is the stated problem (KKT, LQR equivalence), solutions meet their rows,
the tangent planes contain the plan and exclude the obstacle, the L1 stage takes over when the
hard QP is infeasible; the thesis MPC reproduces its table; the NLP reference is exact."""

from __future__ import annotations

import numpy as np
import pytest

from mjformation.controllers import make_controller
from mjformation.controllers.base import ControlSetup, Observation, ParamError
from mjformation.controllers.lqr import dlqr
from mjformation.controllers.mpc import MpcController, MpcParams, build_mpc_qp
from mjformation.controllers.mpc_thesis import MpcThesisController
from mjformation.geometry import Box, Sphere
from mjformation.sim.loop import run
from tests.test_clf_cbf import exact_next, model, ref_sample, thesis_scene


def static_setup(m, ref, obstacles=(), steps=60):
    return ControlSetup(model=m, obstacles=tuple(obstacles), preview=lambda k: ref,
                        n_steps=steps, seed=0)


def test_mpc_with_lqr_terminal_cost_is_the_lqr():
    m = model(2, 2, dt=0.1, umax=50.0, vmax=50.0)
    ref = ref_sample([[1.0, 0.5], [-1.0, 0.2]], vel=[[0.3, 0.0]] * 2)
    p = np.array([[0.8, 0.3], [-1.1, 0.4]])
    v = np.array([[0.2, -0.1], [0.35, 0.05]])
    for h in (1, 3, 10):
        prm = {"horizon": h, "terminal_cost": "lqr", "obstacles": False,
               "agent_barriers": False, "eps": 1e-9, "max_iter": 100000}
        ctrl = MpcController(prm)
        moving = [ref_sample(ref.positions + k * 0.1 * ref.velocities, ref.velocities)
                  for k in range(h + 1)]
        ctrl.reset(ControlSetup(m, (), lambda k, mv=moving, hh=h: mv[min(k, hh)], 10, 0))
        cmd = ctrl(Observation(0, 0.0, p, v, moving[0], ()))
        K, _ = dlqr(m.A_axis, m.B_axis, np.diag([10.0, 1.0]), np.array([[1.0]]))
        u_lqr = -(K[0, 0] * (p - ref.positions) + K[0, 1] * (v - ref.velocities))
        np.testing.assert_allclose(cmd.u, u_lqr, atol=1e-5)


def test_mpc_qp_solution_satisfies_kkt():
    m = model(3, 2, dt=0.2)
    refs = [ref_sample([[k * 0.1, 0.0], [1.0, k * 0.05], [0.0, 1.0]], vel=[[0.5, 0.0],
                                                                           [0.0, 0.25],
                                                                           [0.0, 0.0]])
            for k in range(6)]
    p = np.array([[0.2, 0.3], [1.1, -0.2], [-0.1, 1.2]])
    v = np.zeros((3, 2))
    prm = MpcParams(horizon=5, obstacles=False, agent_barriers=False)
    qp, lay = build_mpc_qp(m, p, v, refs, (), prm)
    P = qp.P.toarray()
    P = P + np.triu(P, 1).T
    A = qp.A.toarray()
    eq = np.isclose(qp.l, qp.u)
    Aeq, beq = A[eq], qp.l[eq]
    n = A.shape[1]
    kkt = np.block([[P, Aeq.T], [Aeq, np.zeros((len(beq), len(beq)))]])
    sol = np.linalg.solve(kkt, np.concatenate([-qp.q, beq]))
    z = sol[:n]
    # the bounds are not active here, so the equality-constrained optimum is the QP's
    az = A @ z
    assert np.all(az >= qp.l - 1e-9) and np.all(az <= qp.u + 1e-9)
    ctrl = MpcController({"horizon": 5, "obstacles": False, "agent_barriers": False,
                          "eps": 1e-9, "max_iter": 100000})
    ctrl.reset(ControlSetup(m, (), lambda k: refs[min(k, 5)], 10, 0))
    cmd = ctrl(Observation(0, 0.0, p, v, refs[0], ()))
    X, U, _ = lay.split(z)
    np.testing.assert_allclose(cmd.u, U[0], atol=1e-6)
    np.testing.assert_allclose(ctrl.plan[0], X, atol=1e-6)
    # dynamics hold along the returned plan
    (a00, a01), (a10, a11) = m.A_axis
    b0, b1 = m.B_axis[:, 0]
    Xp, Up = ctrl.plan
    np.testing.assert_allclose(Xp[1:, :, :2], a00 * Xp[:-1, :, :2] + a01 * Xp[:-1, :, 2:]
                               + b0 * Up, atol=1e-8)


def test_mpc_tracking_converges():
    m = model(3, 2, dt=0.1)
    ref = ref_sample([[2.0, 0.0], [2.0, 1.0], [3.0, 0.5]])
    p = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.5]])
    v = np.zeros((3, 2))
    ctrl = MpcController({"horizon": 8})
    ctrl.reset(static_setup(m, ref))
    for k in range(80):
        cmd = ctrl(Observation(k, k * m.dt, p, v, ref, ()))
        assert cmd.info.status == "solved"
        p, v = exact_next(m, p, v, cmd.u)
    assert np.max(np.abs(p - ref.positions)) < 1e-2 and np.max(np.abs(v)) < 1e-2


def obstacle_scene():
    m = model(2, 2, dt=0.1)
    obstacles = [Sphere("s", [1.5, 0.05], 0.5, margin=0.1),
                 Box("b", [3.5, -0.4], [0.3, 0.5], [20.0], margin=0.1)]
    ref = ref_sample([[5.0, 0.0], [5.0, 1.0]])
    p = np.array([[0.0, 0.0], [0.0, 1.0]])
    v = np.zeros((2, 2))
    return m, obstacles, ref, p, v


def test_halfspaces_contain_the_plan_and_exclude_the_obstacle():
    m, obstacles, ref, p, v = obstacle_scene()
    ctrl = MpcController({"horizon": 8})
    ctrl.reset(static_setup(m, ref, obstacles))
    checked = 0
    for k in range(60):
        cmd = ctrl(Observation(k, k * m.dt, p, v, ref, tuple(obstacles)))
        assert cmd.info.status == "solved"
        rows = ctrl.last_rows
        n, b, act = rows["obstacle_normal"], rows["obstacle_offset"], rows["obstacle_active"]
        X = ctrl.plan[0][1:, :, :2]  # planned positions at steps 1..h
        lhs = np.einsum("jnkd,jnd->jnk", n, X)
        assert np.all(lhs[act] >= b[act] - 1e-4)  # the plan meets its half-spaces
        # ... and each half-space excludes the inflated obstacle: its boundary point
        # q = p_bar - h(p_bar) n is on the inflated surface, where sd - inflate = 0
        slots = rows["obstacle_slot"]
        for j, i, s in zip(*np.nonzero(act), strict=True):
            ob = obstacles[slots[j, i, s]]
            infl = ob.margin + m.radius + ctrl.params.backoff
            pb = ctrl.last_p_bar[j, i]
            hb = float(n[j, i, s] @ pb - b[j, i, s])
            q = pb - hb * n[j, i, s]
            assert abs(ob.signed_distance(q[None])[0] - infl) < 1e-6
            # points on the safe side of the plane are outside the inflated obstacle
            probe = q + 1e-3 * n[j, i, s]
            assert ob.signed_distance(probe[None])[0] >= infl
            checked += 1
        p, v = exact_next(m, p, v, cmd.u)
        sd = np.array([[o.signed_distance(p[i:i + 1])[0] - o.margin - m.radius
                        for o in obstacles] for i in range(2)])
        assert sd.min() >= -1e-6
    assert checked > 0


def test_every_hard_qp_meets_its_rows():
    m, obstacles, ref, p, v = obstacle_scene()
    ctrl = MpcController({"horizon": 6})
    ctrl.reset(static_setup(m, ref, obstacles))
    for k in range(30):
        cmd = ctrl(Observation(k, k * m.dt, p, v, ref, tuple(obstacles)))
        lay = ctrl.hard
        z = ctrl._z
        az = lay.A @ z  # lay.A.data holds this step's values (hard_violation wrote them)
        assert np.all(az >= lay.l - 5e-5) and np.all(az <= lay.u + 5e-5)
        assert cmd.info.violation < 5e-5
        p, v = exact_next(m, p, v, cmd.u)


def test_relinearisation_pass_runs():
    m, obstacles, ref, p, v = obstacle_scene()
    ctrl = MpcController({"horizon": 6, "relinearize": 1})
    ctrl.reset(static_setup(m, ref, obstacles))
    for k in range(20):
        cmd = ctrl(Observation(k, k * m.dt, p, v, ref, tuple(obstacles)))
        assert cmd.info.status == "solved"
        p, v = exact_next(m, p, v, cmd.u)


def test_infeasible_hard_qp_goes_to_the_l1_stage():
    m = model(1, 2, umax=5.0)
    walls = [Box(f"w{k}", c, hs, margin=0.25) for k, (c, hs) in enumerate(
        [([0.6, 0.0], [0.2, 1.0]), ([-0.6, 0.0], [0.2, 1.0]),
         ([0.0, 0.6], [1.0, 0.2]), ([0.0, -0.6], [1.0, 0.2])])]
    p = np.array([[0.0, 0.0]])
    v = np.array([[2.0, 0.0]])
    ref = ref_sample([[3.0, 0.0]])
    ctrl = MpcController({"horizon": 4, "max_obstacles_per_agent": 4})
    ctrl.reset(static_setup(m, ref, walls))
    cmd = ctrl(Observation(0, 0.0, p, v, ref, tuple(walls)))
    assert cmd.info.status == "relaxed" and cmd.info.slack > 0
    assert np.all(np.isfinite(cmd.u)) and np.max(np.abs(cmd.u)) <= m.max_input + 1e-9
    ctrl = MpcController({"horizon": 4, "max_iter": 1})
    ctrl.reset(static_setup(m, ref, walls))
    cmd = ctrl(Observation(0, 0.0, p, v, ref, tuple(walls)))
    assert cmd.info.status == "fallback" and "braking" in cmd.info.message
    np.testing.assert_allclose(cmd.u, np.clip(-v / m.dt, -5.0, 5.0))


def test_pairs_stay_separated_head_on():
    m = model(2, 2, dt=0.1)
    p = np.array([[0.0, 0.0], [4.0, 0.02]])
    v = np.zeros((2, 2))
    ref = ref_sample([[4.0, 0.0], [0.0, 0.0]])  # swap
    ctrl = MpcController({"horizon": 8})
    ctrl.reset(static_setup(m, ref))
    c = 2 * m.radius + ctrl.params.agent_margin
    for k in range(60):
        cmd = ctrl(Observation(k, k * m.dt, p, v, ref, ()))
        assert cmd.info.status == "solved"
        p, v = exact_next(m, p, v, cmd.u)
        assert np.linalg.norm(p[0] - p[1]) >= c - 1e-6


def test_mpc_params_are_validated():
    with pytest.raises(ParamError):
        MpcController({"horizon": 0})
    with pytest.raises(ParamError):
        MpcController({"terminal_cost": "none"})
    ctrl = make_controller("mpc", {"horizon": 1})
    assert ctrl.command_kind == "acceleration"


# ---------------------------------------------------------------- thesis MPC
def test_thesis_mpc_h1_straight_reproduces_the_table():
    # no obstacles: the thesis returns its noise-free pre-run; velocity_noise 0 makes that
    # explicit whatever order the loop asks the controller for its noise.
    ctrl = MpcThesisController({"horizon": 1, "velocity_noise": 0.0})
    res = run(thesis_scene("straight"), controller=ctrl, plant="linear")
    assert ctrl.constrained is False and ctrl.plant_velocity_noise() == 0.0
    assert res.metrics["distance"] == pytest.approx(132.60, abs=0.01)
    assert res.metrics["energy"] == pytest.approx(13.03, abs=0.01)


@pytest.mark.slow
def test_thesis_mpc_h10_wave_reproduces_the_table():
    ctrl = MpcThesisController({"horizon": 10, "velocity_noise": 0.0})
    res = run(thesis_scene("wave"), controller=ctrl, plant="linear")
    assert res.metrics["distance"] == pytest.approx(205.49, abs=0.01)
    assert res.metrics["energy"] == pytest.approx(141.00, abs=0.02)


def test_thesis_algorithm_2_1_planes():
    sc = thesis_scene("wave", [(15, 15, 7)], steps=200)
    ctrl = MpcThesisController({"horizon": 10})
    res = run(sc, controller=ctrl, plant="linear", )
    assert ctrl.constrained is True  # the pre-run crosses the circle
    assert ctrl.plant_velocity_noise() == 0.05
    # the planes are tangent to the inflated circle, facing the pre-run position
    n, b, act = ctrl.thesis_rows(20)
    pre = ctrl.pre_positions
    c = np.array([15.0, 15.0])
    for j in range(10):
        if not act[j, 0, 0]:
            continue
        q = pre[20 + j + 1 + 1, 0]
        assert np.allclose(n[j, 0, 0], (q - c) / np.linalg.norm(q - c))
        assert np.isclose(b[j, 0, 0] - n[j, 0, 0] @ c, 8.0)  # r + margin
    # distance in the right range of the table's 213.17 (energy depends on the noise draw)
    assert res.metrics["distance"] == pytest.approx(213.17, rel=0.02)
    assert set(res.trajectory.status.tolist()) <= {"solved", "relaxed"}


# ---------------------------------------------------------------- NLP reference
@pytest.fixture(scope="module")
def nlp_scene():
    m, obstacles, ref, p, v = obstacle_scene()
    return m, obstacles, ref, p, v


def test_nlp_is_exact_and_no_worse_than_tangent_planes(nlp_scene):
    m, obstacles, ref, p, v = nlp_scene
    nlp = make_controller("mpc_nlp", {"horizon": 8})
    nlp.reset(static_setup(m, ref, obstacles))
    qp = MpcController({"horizon": 8, "eps": 1e-8, "max_iter": 100000})
    qp.reset(static_setup(m, ref, obstacles))
    (a00, a01), _ = m.A_axis

    def cost(ctrl):
        X, U = ctrl.plan
        e = X[1:] - np.concatenate([np.broadcast_to(ref.positions, X[1:, :, :2].shape),
                                    np.zeros_like(X[1:, :, 2:])], axis=2)
        return (10 * np.sum(e[:, :, :2] ** 2) + 1 * np.sum(e[:, :, 2:] ** 2)
                + np.sum(U ** 2))

    compared = 0
    for k in range(25):
        obs = Observation(k, k * m.dt, p, v, ref, tuple(obstacles))
        cmd = nlp(obs)
        assert cmd.info.status == "solved", cmd.info.message
        X = nlp.plan[0][1:, :, :2]
        for o in obstacles:  # exact constraints at every planned step
            sd = o.signed_distance(X.reshape(-1, 2)) - o.margin - m.radius
            assert sd.min() >= -1e-6
        qp.plan = None  # same linearisation points as a cold start: p + j dt v
        qp.plan_step = -10
        qcmd = qp(obs)
        if qcmd.info.status == "solved":
            # convex obstacles: the tangent-plane set is inside the exact one
            assert cost(nlp) <= cost(qp) + 1e-4
            compared += 1
        p, v = exact_next(m, p, v, cmd.u)
    assert compared > 0
