"""The discrete (A, B) the controllers use is the map MuJoCo integrates over a control period.

mjd_transitionFD linearises one physics step: dx+ = A_s dx + B_s dctrl with the state
[qpos (nv), qvel (nv)]. Holding ctrl over n substeps composes to A = A_s^n,
B = sum_i A_s^i B_s. With ctrl = m a the acceleration input map is B / m.

MuJoCo 4.0.1's mjd_transitionFD refuses the RK4 integrator ("RK4 integrator is not
supported"), and RK4 is the integrator that makes zero-order hold exact. So the RK4 map is
linearised the same way mjd_transitionFD does it, by central finite differences of mj_step,
composed over the substeps; mjd_transitionFD itself is checked on the Euler integrator, where
it does apply, to make sure the composition and index bookkeeping are right.
"""

import mujoco
import numpy as np
import pytest

from mjformation.core.dynamics import agent_model
from mjformation.scenario.initial import initial_state
from mjformation.scenario.load import load_scenario_dict
from mjformation.scenario.obstacles import obstacles_from_configs
from mjformation.scene.builder import build_scene

from .conftest import make_raw


def fd_step_transition(model, data, eps=1e-6):
    """(A_s, B_s) of one mj_step by central differences (what mjd_transitionFD computes)."""
    nv, nu = model.nv, model.nu
    x0 = np.concatenate([data.qpos, data.qvel])
    u0 = data.ctrl.copy()

    def step(x, u):
        d = mujoco.MjData(model)
        d.qpos[:], d.qvel[:], d.ctrl[:] = x[:nv], x[nv:], u
        mujoco.mj_step(model, d)
        return np.concatenate([d.qpos, d.qvel])

    A_s = np.zeros((2 * nv, 2 * nv))
    B_s = np.zeros((2 * nv, nu))
    for j in range(2 * nv):
        e = np.zeros(2 * nv)
        e[j] = eps
        A_s[:, j] = (step(x0 + e, u0) - step(x0 - e, u0)) / (2 * eps)
    for j in range(nu):
        e = np.zeros(nu)
        e[j] = eps
        B_s[:, j] = (step(x0, u0 + e) - step(x0, u0 - e)) / (2 * eps)
    return A_s, B_s


def composed_transition(model, data, substeps):
    if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        A_s, B_s = fd_step_transition(model, data)
    else:
        nv, nu = model.nv, model.nu
        A_s = np.zeros((2 * nv, 2 * nv))
        B_s = np.zeros((2 * nv, nu))
        mujoco.mjd_transitionFD(model, data, 1e-6, True, A_s, B_s, None, None)
    A = np.linalg.matrix_power(A_s, substeps)
    B = sum(np.linalg.matrix_power(A_s, i) @ B_s for i in range(substeps))
    return A, B


@pytest.mark.parametrize("dim,dt,timestep,mass,damping", [(2, 0.1, 0.01, 1.0, 0.0),
                                                           (3, 0.5, 0.01, 2.5, 0.0),
                                                           (2, 0.2, 0.005, 1.0, 0.4)])
def test_discrete_model_matches_mujoco(dim, dt, timestep, mass, damping):
    raw = make_raw(sim={"control_period": dt, "timestep": timestep, "plant": "mujoco"},
                   agents={"count": 2, "dim": dim, "mass": mass, "damping": damping,
                           "initial": {"kind": "circle", "radius": 3.0}},
                   reference={"kind": "static"})
    sc = load_scenario_dict(raw)
    p0, _ = initial_state(sc)
    scene = build_scene(sc, obstacles_from_configs(sc.obstacles, dim), initial_positions=p0)
    m = scene.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    A_mj, B_mj = composed_transition(m, d, sc.sim.substeps)
    model = agent_model(sc.agents, dt)
    A_ax, B_ax = model.A_axis, model.B_axis
    nv = m.nv
    for i in range(sc.agents.count):
        for ax in range(dim):
            q = scene.qvel_adr[i, ax]  # slide joints: qpos and qvel addresses coincide in dof
            c = scene.ctrl_adr[i, ax]
            rows = [q, nv + q]
            A_axis = A_mj[np.ix_(rows, rows)]
            B_axis = B_mj[np.ix_(rows, [c])] * mass  # ctrl = m a
            tol = 1e-6 if damping == 0 else 1e-5  # RK4 vs exp() with damping: O(h^4)
            np.testing.assert_allclose(A_axis, A_ax, atol=tol)
            np.testing.assert_allclose(B_axis, B_ax, atol=tol)


def test_linear_and_mujoco_plants_agree_without_contact():
    from mjformation.api import run

    raw = make_raw(sim={"control_period": 0.1, "steps": 30, "plant": "mujoco"},
                   agents={"count": 3, "initial": {"kind": "circle", "radius": 2.0}})
    sc = load_scenario_dict(raw)
    a = run(sc, plant="linear").trajectory
    b = run(sc, plant="mujoco").trajectory
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-8)


def test_mjd_transitionFD_composition_on_euler():
    """mjd_transitionFD (Euler) composed over substeps equals our FD composition of Euler steps,
    and both equal semi-implicit Euler's closed form: per substep h, [[1, h], [0, 1]] with
    input column [h^2, h] / m."""
    raw = make_raw(sim={"control_period": 0.1, "timestep": 0.01, "plant": "mujoco",
                        "integrator": "Euler"},
                   agents={"count": 1, "initial": {"kind": "circle", "radius": 1.0}},
                   reference={"kind": "static"})
    sc = load_scenario_dict(raw)
    p0, _ = initial_state(sc)
    scene = build_scene(sc, [], initial_positions=p0)
    m = scene.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    A1, B1 = composed_transition(m, d, 10)
    A_s, B_s = fd_step_transition(m, d)
    A2 = np.linalg.matrix_power(A_s, 10)
    np.testing.assert_allclose(A1, A2, atol=1e-8)
    h = 0.01
    step_A = np.array([[1, h], [0, 1]])
    step_B = np.array([[h * h], [h]])
    A_c = np.linalg.matrix_power(step_A, 10)
    B_c = sum(np.linalg.matrix_power(step_A, i) @ step_B for i in range(10))
    q, c, nv = scene.qvel_adr[0, 0], scene.ctrl_adr[0, 0], m.nv
    rows = [q, nv + q]
    np.testing.assert_allclose(A1[np.ix_(rows, rows)], A_c, atol=1e-8)
    np.testing.assert_allclose(B1[np.ix_(rows, [c])], B_c, atol=1e-8)
