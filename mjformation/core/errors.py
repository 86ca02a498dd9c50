"""One error hierarchy for everything mjformation raises on purpose.

``ScenarioError`` is bad input: it names the file, the key path and the offending value, and
the CLI turns it into a one-line message with exit code 2. The others happen mid-run; the
loop keeps the partial trajectory before re-raising them.
"""

from __future__ import annotations

import reprlib
from typing import Any

#: the longest message a ScenarioError formats to (the CLI adds ``mjformation: error: ``, so
#: a printed error line stays within 300 characters); the key path is kept whole up to
#: ``_KEY_MAX``, the file name, the value's repr and the reason are shortened to fit.
MESSAGE_MAX = 279
_FILE_MAX = 80
_KEY_MAX = 100
_VALUE_MAX = 80

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 4, 12, 12, 8
_REPR.maxset = _REPR.maxfrozenset = _REPR.maxdeque = _REPR.maxarray = 12
_REPR.maxstring, _REPR.maxlong, _REPR.maxother = _VALUE_MAX, 40, _VALUE_MAX


def _one_line(text: str) -> str:
    """``text`` with every line break and control character shown as a space."""
    return "".join(c if c.isprintable() else " " for c in text)


def shorten(text: str, limit: int, keep: str = "end") -> str:
    """``text`` on one line and at most ``limit`` characters: the middle cut out and shown
    as ``...`` (``keep="start"``: the end cut instead)."""
    text = _one_line(text)
    if len(text) <= limit:
        return text
    if keep == "start":
        return text[:limit - 3] + "..."
    head = (limit - 3) // 2
    return text[:head] + "..." + text[len(text) - (limit - 3 - head):]


def short_repr(value: Any) -> str:
    """``repr(value)``, bounded: long containers and strings elided, at most 80 characters
    (never more than a few levels deep, so a huge or self-referencing value costs little)."""
    try:
        text = _REPR.repr(value)
    except Exception:  # noqa: BLE001  (a user object whose __repr__ fails)
        text = f"<{type(value).__name__}>"
    return shorten(text, _VALUE_MAX)


class MjformationError(Exception):
    """Base class of every deliberate mjformation error."""


class ScenarioError(MjformationError, ValueError):
    """Bad scenario input: ``file: key.path = value: reason``, one line of at most
    :data:`MESSAGE_MAX` characters (file, value and reason shortened to fit, the key path
    kept).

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
        where = shorten(str(self.file or "<scenario>"), _FILE_MAX)
        if self.key:
            where += f": {shorten(str(self.key), _KEY_MAX)}"
        if self.value is not ScenarioError._MISSING:
            where += f" = {short_repr(self.value)}"
        room = max(MESSAGE_MAX - len(where) - 2, 20)
        return f"{where}: {shorten(str(self.reason), room, keep='start')}"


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
