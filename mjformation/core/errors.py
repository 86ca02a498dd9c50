"""One error hierarchy for everything mjformation raises on purpose.

``ScenarioError`` is bad input: it names the file, the key path and the offending value, and
the CLI turns it into a one-line message with exit code 2. The others happen mid-run; the
loop keeps the partial trajectory before re-raising them.
"""

from __future__ import annotations

from typing import Any


class MjformationError(Exception):
    """Base class of every deliberate mjformation error."""


class ScenarioError(MjformationError, ValueError):
    """Bad scenario input: ``file: key.path = value: reason``.

    Args:
        message: what is wrong and, where it helps, what is allowed.
        file: the scenario file (or ``<cli>`` / ``<dict>`` for input that came another way).
        key: dotted key path inside the file, e.g. ``agents.radius``.
        value: the offending value (shown with ``repr``).
    """

    _MISSING = object()

    def __init__(self, message: str, file: str | None = None, key: str | None = None,
                 value: Any = _MISSING):
        self.reason = message
        self.file = file
        self.key = key
        self.value = value
        super().__init__(self._format())

    def _format(self) -> str:
        where = self.file or "<scenario>"
        if self.key:
            where += f": {self.key}"
        if self.value is not ScenarioError._MISSING:
            where += f" = {self.value!r}"
        return f"{where}: {self.reason}"


class SolverError(MjformationError):
    """A solver could not be set up at all (a failed solve at run time is data, not this)."""


class PhysicsError(MjformationError):
    """The simulation diverged or MuJoCo raised a warning; names the step and the agent."""

    def __init__(self, message: str, step: int | None = None, agent: int | None = None):
        self.step = step
        self.agent = agent
        parts = [message]
        if step is not None:
            parts.append(f"at control step {step}")
        if agent is not None:
            parts.append(f"(agent {agent})")
        super().__init__(" ".join(parts))


class RenderError(MjformationError):
    """No OpenGL backend could render off-screen; the message says how to fix it."""
