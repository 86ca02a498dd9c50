"""Per-agent discrete LQR tracking the formation slots.

For each agent, with x = [p; v] (2d,), reference r = [p_slot; v_slot] and the exact discrete
double integrator (A, B) at the control period:

    u = a_ff - K (x - r),   K = (R + B' P B)^-1 B' P A,
    P = A' P A - A' P B (R + B' P B)^-1 B' P A + Q   (the DARE, solved once per run),

which minimises sum_k (x_k - r)' Q (x_k - r) + u_k' R u_k for a constant reference, the
optimal cost from x0 being x0' P x0 (checked in the tests). Q = q I, R = r I. The command is
clipped to |u| <= max_input (a saturated step says so in SolveInfo.message). The thesis'
own LQR is :class:`mjformation.controllers.thesis.lqr.LqrThesisController`.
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
from mjformation.core.validation import check_positive, param
from mjformation.qp.riccati import dlqr

_ANALYTIC = SolveInfo(status=ANALYTIC)  # shared, read-only: nothing to solve
_SATURATED = SolveInfo(status=ANALYTIC, message="saturated")


@dataclass(frozen=True)
class LqrParams:
    """The LQR's weights (Q = q I, R = r I) and feed-forward."""

    q: float = param(10.0, doc="state weight: Q = q I on [p; v]")
    r: float = param(1.0, doc="input weight: R = r I")
    feedforward: bool = param(True, doc="add the reference acceleration a_ff to the command")


@dataclass(frozen=True)
class LqrDesign:
    """What reset designs the gain for: the model, Q = q I, R = r I, whether to add the
    reference acceleration and clip to max_input, and the scale on the reference velocity."""

    model: AgentModel
    q: float
    r: float
    feedforward: bool
    clip: bool
    velocity_scale: float


class LqrController(Controller):
    name = "lqr"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = LqrParams

    def validate_params(self) -> None:
        check_positive(self.params, "q", "r")

    def design(self, setup: ControlSetup) -> LqrDesign:
        """The controller's own model and parameters (a variant overrides this)."""
        return LqrDesign(setup.model, self.params.q, self.params.r, self.params.feedforward,
                         clip=True, velocity_scale=1.0)

    def reset(self, setup: ControlSetup) -> None:
        d = self.design(setup)
        model = d.model
        self.model = model
        A, B = model.agent_matrices
        self.K, self.P = dlqr(A, B, d.q * np.eye(A.shape[0]), d.r * np.eye(B.shape[1]))
        self.A, self.B = A, B
        self.dim = model.dim
        # u = -Kp (p - p_ref) - Kv (v - v_ref): the two halves of K on x = [p; v], transposed
        # once so a step is two small matrix products.
        self.Kp_T = np.ascontiguousarray(self.K[:, :model.dim].T)
        self.Kv_T = np.ascontiguousarray(self.K[:, model.dim:].T)
        self.add_feedforward = d.feedforward
        self.clip = d.clip
        self.velocity_scale = d.velocity_scale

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
