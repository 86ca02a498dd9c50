"""The thesis MPC (mpc_thesis): its exact dense QP solver against OSQP, the condensed QP against
the sparse (X, U) formulation it replaces, the ladder hard -> L1 -> braking with honest
statuses, and the thesis table rows it reproduces (the compare preset's own scenarios)."""

from __future__ import annotations

import dataclasses

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from mjformation.api import run
from mjformation.campaign.compare import compare_specs
from mjformation.controllers.thesis.mpc import (
    SLACK_WEIGHT,
    CondensedProblem,
    MpcThesisController,
    prediction_matrices,
    stack_reference,
)
from mjformation.core.types import AgentModel, Observation
from mjformation.qp.dense_dual import QP_INFEASIBLE, QP_MAX_ITER, QP_SOLVED, solve_dense_qp
from mjformation.scenario.load import load_scenario

A_AXIS = np.array([[1.0, 0.5], [0.0, 1.0]])
B_AXIS = np.array([[0.125], [0.5]])


def thesis_model(n_agents: int = 5) -> AgentModel:
    return AgentModel("double_integrator", 2, n_agents, 0.5, A_AXIS, B_AXIS, 10.0, 50.0, 0.5)


def osqp_solve(P, q, A, l, u):
    """Independent reference: OSQP at 1e-10 with polishing; (x, status)."""
    m = osqp.OSQP()
    m.setup(P=sp.csc_matrix(np.triu(P)), q=q, A=sp.csc_matrix(A), l=l, u=u, eps_abs=1e-10,
            eps_rel=1e-10, max_iter=200000, polishing=True, verbose=False)
    r = m.solve(raise_error=False)
    return r.x, r.info.status


def random_qp(rng, n, m, feasible=True, degenerate=False):
    L = rng.normal(size=(n, n))
    H = L @ L.T + 0.1 * np.eye(n)
    c = 5.0 * rng.normal(size=n)
    A = rng.normal(size=(m, n))
    x0 = rng.normal(size=n)
    b = A @ x0 - rng.random(m) * (rng.random() < 0.5)  # x0 feasible, often on the rows
    if degenerate and m > 3:  # a dependent row and a switched-off row
        A[1], b[1] = 2.0 * A[0], 2.0 * b[0]
        b[3] = -np.inf
    if not feasible:  # a'x >= b0 + 1 and -a'x >= -b0: empty
        A = np.vstack([A, -A[:1]])
        b = np.append(b + np.eye(m)[0], -b[0])
    return H, c, A, b


# ---------------------------------------------------------------- dense QP solver
def test_dense_qp_matches_osqp_and_certifies_infeasibility():
    rng = np.random.default_rng(0)
    for trial in range(150):
        n, m = int(rng.integers(1, 10)), int(rng.integers(1, 25))
        feasible = trial % 5 != 0
        H, c, A, b = random_qp(rng, n, m, feasible, degenerate=trial % 3 == 0)
        on = np.isfinite(b)
        res = solve_dense_qp(H, np.linalg.inv(H), c, A, b)
        x_ref, st = osqp_solve(H, c, A[on], b[on], np.full(on.sum(), np.inf))
        if feasible:
            assert res.status == QP_SOLVED and st == "solved", (trial, res.status, st)
            np.testing.assert_allclose(res.x, x_ref, atol=1e-6 * max(1, np.abs(x_ref).max()))
            # KKT from the data: rows met, multipliers >= 0, stationarity
            assert np.all(A[on] @ res.x - b[on] >= -1e-9)
            assert np.all(res.lam >= -1e-9)
            grad = H @ res.x + c - A[res.active].T @ res.lam
            assert np.abs(grad).max() <= 1e-8 * max(1.0, np.abs(c).max())
        else:
            assert res.status == QP_INFEASIBLE and not res.trusted
            assert st == "primal infeasible"


def test_dense_qp_warm_start_any_guess_gives_the_same_answer():
    rng = np.random.default_rng(1)
    for _ in range(40):
        H, c, A, b = random_qp(rng, 8, 20)
        Hinv = np.linalg.inv(H)
        cold = solve_dense_qp(H, Hinv, c, A, b)
        exact = solve_dense_qp(H, Hinv, c, A, b, warm=np.isin(np.arange(20), cold.active))
        bad = solve_dense_qp(H, Hinv, c, A, b, warm=rng.random(20) < 0.5)
        for r in (exact, bad):
            assert r.status == QP_SOLVED
            np.testing.assert_allclose(r.x, cold.x, atol=1e-8)
        assert exact.iterations == 0  # the right guess: verified, no iteration


def test_dense_qp_status_is_honest_when_capped():
    rng = np.random.default_rng(2)
    H, c, A, b = random_qp(rng, 6, 12)
    full = solve_dense_qp(H, np.linalg.inv(H), c, A, b)
    assert full.status == QP_SOLVED and full.iterations >= 2
    capped = solve_dense_qp(H, np.linalg.inv(H), c, A, b, max_iter=1)
    assert capped.status == QP_MAX_ITER and not capped.trusted


# ---------------------------------------------------------------- condensed formulation
def test_prediction_matrices_match_the_dynamics():
    rng = np.random.default_rng(3)
    h = 7
    Phi, Gam = prediction_matrices(thesis_model(), h)
    s0, u = rng.normal(size=2), rng.normal(size=h)
    s = s0.copy()
    for j in range(h):
        s = A_AXIS @ s + B_AXIS[:, 0] * u[j]
        np.testing.assert_allclose(Phi[j] @ s0 + Gam[j] @ u, s, atol=1e-12)


def sparse_thesis_qp(model, h, p, v, R, w, wu, planes=None, soft=False):
    """The sparse formulation the condensed QP replaces, built directly: z = [X_0..X_h (per
    agent [p; v]), U_0..U_{h-1} (N d each), sigma (h N)]; cost sum_{j>=1} w |X_j - R_j|^2 +
    wu |U|^2 (+ sigma^2 + 1000 sigma); X_0 = x, dynamics, |U| <= u_max, planes n' p_{j+1,i}
    (+ sigma_{j,i}) >= b, sigma >= 0."""
    N, d = model.n_agents, model.dim
    ns = 2 * d
    nx, nu = (h + 1) * N * ns, h * N * d
    nsig = h * N if soft else 0
    nz = nx + nu + nsig
    Ai, Bi = model.agent_matrices
    P = np.zeros((nz, nz))
    q = np.zeros(nz)
    P[N * ns: nx, N * ns: nx] = 2 * w * np.eye(nx - N * ns)
    P[nx: nx + nu, nx: nx + nu] = 2 * wu * np.eye(nu)
    Rx = np.concatenate([R[:, :, 0], R[:, :, 1]], axis=2)  # (h, N, 2d) steps 1..h
    q[N * ns: nx] = -2 * w * Rx.ravel()
    if soft:
        P[nx + nu:, nx + nu:] = 2 * np.eye(nsig)
        q[nx + nu:] = SLACK_WEIGHT
    rows, lo, hi = [], [], []

    def X(j, i):
        return (j * N + i) * ns

    def U(j, i):
        return nx + (j * N + i) * d

    x0 = np.concatenate([p, v], axis=1)
    for i in range(N):
        r = np.zeros((ns, nz))
        r[:, X(0, i): X(0, i) + ns] = np.eye(ns)
        rows.append(r), lo.append(x0[i]), hi.append(x0[i])
        for j in range(h):
            r = np.zeros((ns, nz))
            r[:, X(j + 1, i): X(j + 1, i) + ns] = np.eye(ns)
            r[:, X(j, i): X(j, i) + ns] = -Ai
            r[:, U(j, i): U(j, i) + d] = -Bi
            rows.append(r), lo.append(np.zeros(ns)), hi.append(np.zeros(ns))
    r = np.zeros((nu, nz))
    r[:, nx: nx + nu] = np.eye(nu)
    rows.append(r), lo.append(-model.max_input * np.ones(nu)), hi.append(model.max_input
                                                                           * np.ones(nu))
    if planes is not None:
        n, b, act = planes
        for j in range(h):
            for i in range(N):
                for o in range(n.shape[2]):
                    if not act[j, i, o]:
                        continue
                    r = np.zeros((1, nz))
                    r[0, X(j + 1, i): X(j + 1, i) + d] = n[j, i, o]
                    if soft:
                        r[0, nx + nu + j * N + i] = 1.0
                    rows.append(r), lo.append([b[j, i, o]]), hi.append([np.inf])
    if soft:
        r = np.zeros((nsig, nz))
        r[:, nx + nu:] = np.eye(nsig)
        rows.append(r), lo.append(np.zeros(nsig)), hi.append(np.full(nsig, np.inf))
    return P, q, np.vstack(rows), np.concatenate(lo), np.concatenate(hi), (nx, nu, N, d)


def condensed_scene(rng, N=2, h=4, n_o=2):
    model = thesis_model(N)
    p = rng.normal(size=(N, 2))
    v = rng.normal(size=(N, 2))
    ref_p = p[None] + np.cumsum(rng.normal(size=(h, N, 2)) + 1.5, axis=0)
    ref_v = rng.normal(size=(h, N, 2))
    R = np.stack([ref_p, ref_v], axis=2)  # (h, N, [p, v], d)
    return model, p, v, ref_p, ref_v, R


@pytest.mark.parametrize("soft", [False, True])
def test_condensed_step_equals_the_sparse_qp(soft):
    rng = np.random.default_rng(4 + soft)
    h, n_o = 4, 2
    for trial in range(6):
        model, p, v, ref_p, ref_v, R = condensed_scene(rng, h=h, n_o=n_o)
        N = model.n_agents
        prob = CondensedProblem(model, h, 10.0, 0.0 if trial % 2 else 1.0, n_o, soft)
        free_p = prob.set_state(p, v, stack_reference(ref_p, ref_v).reshape(2 * h, -1))
        # planes through points near the free prediction; soft: some beyond reach
        n = rng.normal(size=(h, N, n_o, 2))
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        reach = (5.0 if soft else 0.3) * rng.random((h, N, n_o))
        b = np.einsum("jiod,jid->jio", n, free_p) + reach
        b[0] = np.einsum("jiod,jid->jio", n[:1], free_p[:1])[0] - 0.1  # reachable at j = 1
        act = rng.random((h, N, n_o)) < 0.7
        prob.set_planes(n, b, act, free_p)
        sol = prob.solve(None, 1e-6)
        wu = 0.0 if trial % 2 else 1.0
        P, q, A, lo, hi, (nx, nu, _, d) = sparse_thesis_qp(model, h, p, v, R, 10.0, wu,
                                                            (n, b, act), soft)
        z, st = osqp_solve(P, q, A, lo, hi)
        if st != "solved":
            assert not soft  # the L1 problem is always feasible
            assert sol.status == QP_INFEASIBLE
            continue
        assert sol.trusted
        U = z[nx: nx + nu].reshape(h, N, d)
        np.testing.assert_allclose(prob.first_input(sol.x), U[0], atol=1e-5)
        np.testing.assert_allclose(
            sol.x[:, : prob.nu].reshape(N, d, h), U.transpose(1, 2, 0), atol=1e-5)
        if soft:
            np.testing.assert_allclose(prob.slacks(sol.x), z[nx + nu:].reshape(h, N).T,
                                       atol=1e-5)
        else:  # the predicted positions meet every active plane
            Phi, Gam = prediction_matrices(model, h)
            S0 = np.stack([p, v], axis=1)  # (N, 2, d)
            u = sol.x.reshape(N, d, h)
            pos = np.einsum("jk,ikd->jid", Phi[:, 0], S0) + np.einsum("jt,idt->jid",
                                                                      Gam[:, 0], u)
            lhs = np.einsum("jiod,jid->jio", n, pos)
            assert np.all(lhs[act] - b[act] >= -1e-8)
        assert np.all(np.abs(sol.x[:, : prob.nu]) <= 10.0 + 1e-9)


def test_shifted_warm_start_moves_rows_one_step():
    prob = CondensedProblem(thesis_model(2), 3, 10.0, 0.0, 2, soft=True)
    act = np.zeros((2, prob.m), bool)
    # agent 0: lower box on u_y at t = 1; plane (o = 1, j = 2); sigma_j=1
    act[0, 1 * 3 + 1] = True
    act[0, prob.n_box + 1 * 3 + 2] = True
    act[0, prob.n_box + prob.n_plane + 1] = True
    nxt = prob.shift_active(act)
    assert nxt[1].sum() == 0
    assert set(np.flatnonzero(nxt[0])) == {1 * 3 + 0, prob.n_box + 1 * 3 + 1,
                                           prob.n_box + 1 * 3 + 2,
                                           prob.n_box + prob.n_plane + 0}


# ---------------------------------------------------------------- the thesis table
def thesis_run(traj, obs, row, ctrl=None):
    spec = compare_specs("thesis", [traj], [obs], [row])[0]
    sc = load_scenario(spec.scenario, spec.all_overrides() + [
        f"controller={spec.controller}", f"sim.plant={spec.plant}"])
    return run(sc, controller=ctrl, plots=False)


# no obstacles: noise-free, exact to the printed digits (straight h=10 energy: 38.96 against
# the thesis' 38.98, as before the condensed solver)
@pytest.mark.parametrize("traj,row,dist,energy", [
    ("straight", "MPC h=1", 132.60, 13.03), ("wave", "MPC h=1", 167.58, 87.32),
    ("shifting_wave", "MPC h=1", 201.24, 124.74), ("straight", "MPC h=10", 138.19, 38.96),
    ("wave", "MPC h=10", 205.49, 141.00), ("shifting_wave", "MPC h=10", 246.90, 225.19)])
def test_no_obstacle_rows_reproduce_the_table(traj, row, dist, energy):
    res = thesis_run(traj, "none", row)
    m = res.metrics
    assert abs(m["distance"] - dist) < 0.005 + 1e-9
    assert abs(m["energy"] - energy) < 0.005 + 1e-9
    status = res.trajectory.status
    assert set(status.tolist()) == {"solved"}


@pytest.mark.parametrize("traj,obs,dist,energy", [
    ("wave", "one", 213.17, 209.71), ("wave", "many", 211.82, 234.98),
    ("shifting_wave", "one", 245.51, 260.34), ("shifting_wave", "many", 242.14, 269.20)])
def test_obstacle_rows_h10_within_the_noise_tolerance(traj, obs, dist, energy):
    res = thesis_run(traj, obs, "MPC h=10")
    m = res.metrics
    assert m["distance"] == pytest.approx(dist, rel=0.02)
    assert m["energy"] == pytest.approx(energy, rel=0.10)
    assert set(res.trajectory.status.tolist()) == {"solved"}
    assert np.max(res.trajectory.violation) < 1e-9


def test_replay_only_for_the_pre_run_state():
    ctrl = MpcThesisController({"horizon": 10})
    res = thesis_run("wave", "none", "MPC h=10", ctrl)
    assert ctrl.constrained is False
    # the run is the pre-run (the thesis returns it): same commands
    np.testing.assert_array_equal(res.trajectory.commands,
                                  np.stack([c.u for c in ctrl.pre_commands]))
    k = 30
    ref = ctrl.pre_commands[k]
    p, v = ctrl.pre_positions[k], ctrl.pre_velocities[k]
    obs = Observation(k, k * 0.5, p, v, None)  # the reference is not read for slot 0
    same = ctrl(obs)
    assert "pre-run's answer" in same.info.message
    np.testing.assert_array_equal(same.u, ref.u)
    moved = ctrl(dataclasses.replace(obs, positions=p + 1e-3))
    assert moved.info.status == "solved" and "pre-run's answer" not in moved.info.message
    assert 0 < np.abs(moved.u - ref.u).max() < 0.1  # a real solve, continuous in the state


def test_infeasible_hard_qp_takes_the_l1_stage():
    # straight, many obstacles (not in the thesis table): the pre-run planes are out of
    # reach at some steps, so the hard QP is certified infeasible and the L1 QP answers
    res = thesis_run("straight", "many", "MPC h=10")
    tr = res.trajectory
    status = tr.status.tolist()
    assert set(status) == {"solved", "relaxed"}
    relaxed = np.flatnonzero(tr.status == "relaxed")
    assert np.max(tr.slack[relaxed]) > 1e-4
    assert np.all(tr.slack[tr.status == "solved"] == 0.0)
    assert not np.any(tr.fallback)


def test_prerun_at_first_call_without_initial_state():
    seen = {}

    class Capture(MpcThesisController):
        def reset(self, setup):
            seen["setup"] = setup
            super().reset(setup)

    ctrl = Capture({"horizon": 10})
    res = thesis_run("wave", "one", "MPC h=10", ctrl)
    late = MpcThesisController({"horizon": 10})
    late.reset(dataclasses.replace(seen["setup"], initial_positions=None,
                                   initial_velocities=None))
    assert late.constrained is None and late.thesis_velocity_noise() == 0.05
    tr = res.trajectory
    cmd = late(Observation(0, 0.0, tr.positions[0], tr.velocities[0], None))
    assert late.constrained is True
    np.testing.assert_allclose(late.pre_positions, ctrl.pre_positions, atol=1e-12)
    np.testing.assert_allclose(cmd.u, tr.commands[0], atol=1e-9)
