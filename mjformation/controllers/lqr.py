"""Per-agent discrete LQR tracking the formation slots.

For each agent, with x = [p; v] (2d,), reference r = [p_slot; v_slot] and the exact discrete
double integrator (A, B) at the control period:

    u = a_ff - K (x - r),   K = (R + B' P B)^-1 B' P A,
    P = A' P A - A' P B (R + B' P B)^-1 B' P A + Q   (the DARE, solved once per run),

which minimises sum_k (x_k - r)' Q (x_k - r) + u_k' R u_k for a constant reference, the
optimal cost from x0 being x0' P x0 (checked in the tests). Q = q I, R = r I. The command is
clipped to |u| <= max_input (a saturated step says so in SolveInfo.message).

The ``thesis`` option reproduces the thesis exactly: its plant A = [[1, 1], [0, 1]],
B = [[0], [1]] per axis (the linear plant integrates that model), weights 1000 and 1, the
thesis' per-step velocity reference (see docs/thesis.md on the time base), no feed-forward and
no clipping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjformation.controllers.base import Controller
from mjformation.core.types import (
    ACCELERATION,
    ANALYTIC,
    AgentModel,
    Command,
    ControlSetup,
    Observation,
    SolveInfo,
)
from mjformation.core.validation import check_positive
from mjformation.qp.riccati import dlqr

_ANALYTIC = SolveInfo(status=ANALYTIC)  # shared, read-only: nothing to solve
_SATURATED = SolveInfo(status=ANALYTIC, message="saturated")
THESIS_A_AXIS = np.array([[1.0, 1.0], [0.0, 1.0]])
THESIS_B_AXIS = np.array([[0.0], [1.0]])


@dataclass(frozen=True)
class LqrParams:
    """q: state weight (Q = q I) [-]; r: input weight (R = r I) [-]; feedforward: add the
    reference acceleration; thesis: reproduce the thesis' LQR (plant, weights, time base)."""

    q: float = 10.0
    r: float = 1.0
    feedforward: bool = True
    thesis: bool = False


class LqrController(Controller):
    name = "lqr"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = LqrParams

    def validate_params(self) -> None:
        check_positive(self.params, "q", "r")

    def linear_model(self, model: AgentModel) -> AgentModel:
        if self.params.thesis:
            return model.with_axis_model(THESIS_A_AXIS, THESIS_B_AXIS)
        return model

    def reset(self, setup: ControlSetup) -> None:
        model = self.linear_model(setup.model)
        self.model = model
        q, r = (1000.0, 1.0) if self.params.thesis else (self.params.q, self.params.r)
        A, B = model.agent_matrices
        self.K, self.P = dlqr(A, B, q * np.eye(A.shape[0]), r * np.eye(B.shape[1]))
        self.A, self.B = A, B
        self.dim = model.dim
        # u = -Kp (p - p_ref) - Kv (v - v_ref): the two halves of K on x = [p; v], transposed
        # once so a step is two small matrix products.
        self.Kp_T = np.ascontiguousarray(self.K[:, :model.dim].T)
        self.Kv_T = np.ascontiguousarray(self.K[:, model.dim:].T)
        self.add_feedforward = self.params.feedforward and not self.params.thesis
        self.clip = not self.params.thesis
        # Thesis: the reference velocity is its per-step v (time-base mismatch reproduced).
        self.velocity_scale = setup.time_unit if self.params.thesis else 1.0

    def closed_loop_spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A - self.B @ self.K))))

    def __call__(self, obs: Observation) -> Command:
        # The whole step is a few small array operations; flags were resolved in reset.
        ref = obs.reference
        u = (ref.positions - obs.positions) @ self.Kp_T
        u += (ref.velocities * self.velocity_scale - obs.velocities) @ self.Kv_T
        if self.add_feedforward:
            u += ref.accelerations
        if self.clip and np.abs(u).max() > self.model.max_input:
            np.clip(u, -self.model.max_input, self.model.max_input, out=u)
            return Command(u=u, kind=ACCELERATION, info=_SATURATED)
        return Command(u=u, kind=ACCELERATION, info=_ANALYTIC)
