"""Agent models and their exact discrete maps.

Double integrator per axis, zero-order hold over the control period dt [s]:
    x = [p, v],  x+ = A x + B a,  A = [[1, dt], [0, 1]],  B = [[dt^2 / 2], [dt]].
MuJoCo with the RK4 integrator integrates this exactly (the state is a cubic at most in time
within a step), so the linear plant and the MuJoCo plant agree to round-off: see
``tests/test_dynamics.py``, which checks it against ``mujoco.mjd_transitionFD``.

Single integrator per axis: p+ = p + dt u (u a velocity command). Under MuJoCo the velocity
actuator adds a first-order lag with time constant m / kv, so this map is approximate there.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from mjformation.core.config import AgentsConfig
from mjformation.core.types import AgentModel


def double_integrator_axis(dt: float, damping_rate: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(A (2, 2), B (2, 1)) of one axis of a double integrator under zero-order hold.

    With viscous damping (``damping_rate`` = c / m [1/s]) the continuous model is
    pdot = v, vdot = a - (c/m) v and the map is the matrix exponential of the augmented system.
    """
    if damping_rate == 0.0:
        return np.array([[1.0, dt], [0.0, 1.0]]), np.array([[0.5 * dt * dt], [dt]])
    aug = np.zeros((3, 3))
    aug[0, 1], aug[1, 1], aug[1, 2] = 1.0, -damping_rate, 1.0
    phi = expm(aug * dt)
    return phi[:2, :2], phi[:2, 2:]


def single_integrator_axis(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(A (1, 1), B (1, 1)) of one axis of a single integrator."""
    return np.array([[1.0]]), np.array([[dt]])


def agent_model(agents: AgentsConfig, dt: float) -> AgentModel:
    """The exact discrete model of ``agents`` at control period ``dt`` [s]."""
    if agents.dynamics == "double_integrator":
        a, b = double_integrator_axis(dt, agents.damping / agents.mass)
    elif agents.dynamics == "single_integrator":
        a, b = single_integrator_axis(dt)
    else:
        raise ValueError(f"unknown dynamics {agents.dynamics!r}")
    return AgentModel(dynamics=agents.dynamics, dim=agents.dim, n_agents=agents.count, dt=dt,
                      A_axis=a, B_axis=b, max_input=agents.max_input,
                      max_velocity=agents.max_velocity, radius=agents.radius, mass=agents.mass)
