"""The optional dependencies of the learning environments (the extra ``mjformation[rl]``).

``mjformation.envs`` imports without them; constructing an environment without them raises
:class:`MissingExtraError`, one line naming the extra.
"""

from __future__ import annotations

from mjformation.core.errors import MjformationError

try:
    import gymnasium
    from gymnasium import spaces
except ImportError:  # optional dependency: the extra mjformation[rl]
    gymnasium = spaces = None

try:
    from pettingzoo import ParallelEnv
except ImportError:  # optional dependency: the extra mjformation[rl]
    ParallelEnv = None

EXTRA = "rl"


class MissingExtraError(MjformationError, ImportError):
    """An environment was built without the optional extra ``mjformation[rl]``."""


def require(what: str, package: str = "gymnasium") -> None:
    """Raise :class:`MissingExtraError` unless ``package`` (gymnasium, pettingzoo) imported."""
    present = {"gymnasium": gymnasium is not None, "pettingzoo": ParallelEnv is not None}
    if not present[package]:
        raise MissingExtraError(f"{what} needs {package}, part of the optional extra "
                                f"{EXTRA!r}: pip install 'mjformation[{EXTRA}]'")


#: the base classes (plain ``object`` without the extra, so the module still imports)
GymEnv = gymnasium.Env if gymnasium is not None else object
PettingZooParallelEnv = ParallelEnv if ParallelEnv is not None else object
