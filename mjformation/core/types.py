"""The value types that cross the controller interface, and the agent model.

State convention: agent i has position p_i (d,) and velocity v_i (d,); its discrete model
is x_i+ = A_i x_i + B_i u_i with x_i = [p_i; v_i] (2d,) for the double integrator and
x_i = p_i (d,) for the single integrator. Stacked states are agent by agent.

The per-step value types (Observation, Command, SolveInfo) are slotted, not frozen, dataclasses:
they are built several times per control step and a frozen one costs about 5x more to
construct (docs/architecture.md). Treat them as read-only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mjformation.core.config import Scenario

ACCELERATION = "acceleration"
VELOCITY = "velocity"

# SolveInfo.status values
SOLVED = "solved"  # the solver reported an optimal (or solved-inaccurate-but-checked) answer
ANALYTIC = "analytic"  # closed form, nothing to solve (LQR, potential fields)
FALLBACK = "fallback"  # the solve failed or was untrustworthy; the documented fallback was used
RELAXED = "relaxed"  # solved only after relaxing hard rows (slack on the least important rows)


@dataclass(frozen=True)
class AgentModel:
    """The discrete per-agent model the controllers use.

    dynamics: ``double_integrator`` or ``single_integrator``; dim: d; n_agents: N;
    dt: control period [s]; A_axis, B_axis: the per-axis discrete map
    (double integrator: (2, 2), (2, 1) on [p, v]; single integrator: (1, 1), (1, 1));
    max_input: |u| bound per component; max_velocity: |v| bound per component;
    radius [units]; mass [kg].
    """

    dynamics: str
    dim: int
    n_agents: int
    dt: float
    A_axis: np.ndarray
    B_axis: np.ndarray
    max_input: float
    max_velocity: float
    radius: float
    mass: float = 1.0

    @property
    def agent_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(A_i (n, n), B_i (n, d)) for one agent with x_i = [p; v]: kron(A_axis, I_d)."""
        eye = np.eye(self.dim)
        return np.kron(self.A_axis, eye), np.kron(self.B_axis, eye)

    def with_axis_model(self, A_axis: np.ndarray, B_axis: np.ndarray) -> AgentModel:
        return dataclasses.replace(self, A_axis=np.asarray(A_axis, float),
                                   B_axis=np.asarray(B_axis, float))


@dataclass(frozen=True)
class RefSample:
    """The reference at one time: slot positions and velocities per agent.

    positions, velocities, accelerations: (N, d) slot of each agent [units, units/s, units/s^2];
    centre, centre_velocity: (d,); offsets: (N, d) slot minus centre.
    """

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    centre: np.ndarray
    centre_velocity: np.ndarray
    offsets: np.ndarray


@dataclass(slots=True)
class Observation:
    """What a controller sees at control step ``step`` (time ``t`` = step * dt [s]).

    positions, velocities: (N, d); reference: the slots now; obstacles: the obstacles at t
    (moved if they move); mode: the hybrid automaton's current vertex ("" without one);
    active: (N,) False for agents that do not hold a shape (dismissed);
    neighbours: optional (N, N) symmetric interaction mask in [0, 1] from the hybrid
    supervisor: pairs with 0 neither hold relative positions nor couple (split sub-groups);
    None = every pair.
    """

    step: int
    t: float
    positions: np.ndarray
    velocities: np.ndarray
    reference: RefSample
    obstacles: Sequence[Any] = ()
    mode: str = ""
    active: np.ndarray | None = None
    neighbours: np.ndarray | None = None


@dataclass(frozen=True)
class ControlSetup:
    """What a controller learns once per run, in :meth:`Controller.reset`.

    model: the discrete agent model; obstacles: the obstacles at t = 0; preview(step) -> the
    reference at a (future) control step, for predictive controllers (steps past the end are
    extrapolated); n_steps: control steps in the run; seed: the run seed; scenario: the whole
    scenario (read-only), for controllers that need more; time_unit: seconds per reference
    time unit [s]; initial_positions, initial_velocities: (N, d) the state at t = 0 (None when
    the caller does not know it yet: the controller then learns it from its first observation).
    """

    model: AgentModel
    obstacles: Sequence[Any]
    preview: Callable[[int], RefSample]
    n_steps: int
    seed: int
    scenario: Scenario | None = None
    time_unit: float = 1.0
    initial_positions: np.ndarray | None = None
    initial_velocities: np.ndarray | None = None


@dataclass(slots=True)
class SolveInfo:
    """How a command was obtained.

    status: one of ``solved``, ``analytic``, ``relaxed``, ``fallback``; solver_status: the
    solver's own word (e.g. OSQP's ``solved``); iterations; solve_time [s] (solver only);
    slack: the largest slack used (0 if none); violation: the worst violation of the
    controller's own hard constraints by the returned input (0 when satisfied);
    fallback: True when the input is the fallback, not the solver's answer.
    """

    status: str = ANALYTIC
    solver_status: str = ""
    iterations: int = 0
    solve_time: float = 0.0
    slack: float = 0.0
    violation: float = 0.0
    fallback: bool = False
    message: str = ""


@dataclass(slots=True)
class Command:
    """A controller's output: ``u`` (N, d) of ``kind`` acceleration [units/s^2] or velocity
    [units/s], and how it was obtained."""

    u: np.ndarray
    kind: str
    info: SolveInfo = field(default_factory=SolveInfo)
