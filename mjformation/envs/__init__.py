"""Learning environments over a scenario (the optional extra ``mjformation[rl]``).

* :class:`FormationEnv`: a ``gymnasium.Env`` over the whole team (``mjformation/Formation-v0``;
  ``mjformation/FormationLocal-v0`` gives the same env with one local observation per agent);
* :class:`FormationParallelEnv`: a PettingZoo ``ParallelEnv``, one agent per robot.

Importing this package registers the ids with Gymnasium (when it is installed), so::

    import gymnasium, mjformation.envs
    env = gymnasium.make("mjformation/Formation-v0", scenario="wave_many")

See docs/envs.md.
"""

from mjformation.envs import _deps
from mjformation.envs._deps import MissingExtraError
from mjformation.envs.core import FormationCore, safety_available
from mjformation.envs.parallel import FormationParallelEnv
from mjformation.envs.team import FormationEnv

#: the registered Gymnasium ids and their entry points' fixed keywords
ENV_IDS = {
    "mjformation/Formation-v0": {},
    "mjformation/FormationLocal-v0": {"observation": "local"},
}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (again: a no-op for ids already there)."""
    if _deps.gymnasium is None:
        return
    registry = _deps.gymnasium.envs.registration.registry
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in registry:
            _deps.gymnasium.register(env_id, entry_point="mjformation.envs.team:FormationEnv",
                                     kwargs=dict(kwargs))


register_envs()

__all__ = ["ENV_IDS", "FormationCore", "FormationEnv", "FormationParallelEnv",
           "MissingExtraError", "register_envs", "safety_available"]
