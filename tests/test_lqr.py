"""LQR: DARE solution, closed-loop stability, cost equals x0' P x0, thesis plant."""

import numpy as np
import pytest

from mjformation.controllers.lqr import LqrController
from mjformation.controllers.thesis.lqr import LqrThesisController
from mjformation.controllers.thesis.plant import ThesisPlant
from mjformation.core.dynamics import agent_model, double_integrator_axis
from mjformation.core.types import ControlSetup, Observation, RefSample
from mjformation.qp.riccati import dlqr
from mjformation.scenario.load import load_scenario_dict

from .conftest import make_raw


def _setup(dim=2, n=1, dt=0.1, max_input=1e6):
    sc = load_scenario_dict(make_raw(agents={"count": n, "dim": dim, "max_input": max_input,
                                             "initial": {"kind": "circle", "radius": 2.0}},
                                     sim={"control_period": dt}, reference={"kind": "static"}))
    model = agent_model(sc.agents, dt)
    zero = np.zeros((n, dim))
    ref = RefSample(zero, zero, zero, np.zeros(dim), np.zeros(dim), zero)
    return sc, model, ControlSetup(model=model, obstacles=(), preview=lambda k: ref,
                                   n_steps=10, seed=0, scenario=sc), ref


def test_dlqr_satisfies_dare():
    A, B = double_integrator_axis(0.3)
    Q, R = 7.0 * np.eye(2), np.array([[2.0]])
    K, P = dlqr(A, B, Q, R)
    resid = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q - P
    assert np.abs(resid).max() < 1e-9


@pytest.mark.parametrize("dim", [2, 3])
def test_closed_loop_stable_and_cost_equals_x0_P_x0(dim):
    sc, model, setup, ref = _setup(dim=dim)
    ctrl = LqrController({"q": 5.0, "r": 0.5, "feedforward": False})
    ctrl.reset(setup)
    assert ctrl.closed_loop_spectral_radius() < 1.0
    rng = np.random.default_rng(3)
    p, v = rng.normal(size=(1, dim)), rng.normal(size=(1, dim))
    x0 = np.concatenate([p[0], v[0]])
    A, B = model.agent_matrices
    cost = 0.0
    for k in range(3000):
        obs = Observation(step=k, t=k * model.dt, positions=p, velocities=v, reference=ref)
        u = ctrl(obs).u
        x = np.concatenate([p[0], v[0]])
        cost += 5.0 * x @ x + 0.5 * u[0] @ u[0]
        xn = A @ x + B @ u[0]
        p, v = xn[None, :dim], xn[None, dim:]
    assert cost == pytest.approx(x0 @ ctrl.P @ x0, rel=1e-6, abs=1e-6)


def test_thesis_variant_uses_thesis_plant_and_weights():
    sc, model, setup, ref = _setup(dt=0.5)
    ctrl = LqrThesisController()
    assert isinstance(ctrl, ThesisPlant)
    lm = ctrl.thesis_plant_model(model)
    np.testing.assert_array_equal(lm.A_axis, [[1, 1], [0, 1]])
    np.testing.assert_array_equal(lm.B_axis, [[0], [1]])
    ctrl.reset(setup)
    A, B = lm.agent_matrices
    K, _ = dlqr(A, B, 1000 * np.eye(4), np.eye(2))
    np.testing.assert_allclose(ctrl.K, K)


def test_input_clipped_to_bound():
    sc, model, setup, ref = _setup(max_input=0.5)
    ctrl = LqrController()
    ctrl.reset(setup)
    obs = Observation(step=0, t=0.0, positions=np.array([[100.0, -100.0]]),
                      velocities=np.zeros((1, 2)), reference=ref)
    cmd = ctrl(obs)
    assert np.all(np.abs(cmd.u) <= 0.5 + 1e-12)
    assert cmd.info.message == "saturated"
