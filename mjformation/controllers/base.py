"""The controller interface.

A controller is built from its parameters (a frozen ``Params`` dataclass, validated in
``__init__``), told about the run once with :meth:`Controller.reset`, then called once per
control period with an :class:`~mjformation.core.types.Observation`; it returns a
:class:`~mjformation.core.types.Command`. Controllers never step the physics. A failed solve
is data (``SolveInfo.status``) plus a documented fallback input, never an exception in the
loop and never the solver's garbage.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

from mjformation.core.trajectory import Trajectory
from mjformation.core.types import ACCELERATION, Command, ControlSetup, Observation


class Controller(ABC):
    """Base class: subclasses set ``name``, ``command_kind``, ``Params`` and implement
    :meth:`reset` and :meth:`__call__`.

    ``Params`` is a frozen dataclass whose fields are the controller's parameters; the
    scenario loader checks a file's ``<name>:`` section against it (unknown keys, types).
    ``dynamics`` lists the agent dynamics the controller supports.
    """

    name: ClassVar[str] = ""
    command_kind: ClassVar[str] = ACCELERATION
    dynamics: ClassVar[tuple[str, ...]] = ("double_integrator",)
    Params: ClassVar[type] = type(None)

    def __init__(self, params: Any = None):
        if params is None:
            params = self.Params()
        elif isinstance(params, Mapping):
            params = self.Params(**params)
        self.params = params
        self.validate_params()

    def validate_params(self) -> None:
        """Raise ``ValueError`` naming the field for an impossible parameter value."""

    def run_metrics(self, trajectory: Trajectory) -> dict[str, Any]:
        """Extra metrics this controller defines over a finished run (merged into
        metrics.json; e.g. the H-infinity index). Default: none."""
        return {}

    @abstractmethod
    def reset(self, setup: ControlSetup) -> None:
        """Prepare for a run (solve Riccati equations, set up QPs)."""

    @abstractmethod
    def __call__(self, obs: Observation) -> Command:
        """The command for this control step."""
