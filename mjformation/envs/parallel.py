"""The PettingZoo environment: one agent per robot, local observations, per-agent rewards."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mjformation.core.config import Scenario
from mjformation.envs import _deps
from mjformation.envs.core import EnvParts


class FormationParallelEnv(EnvParts, _deps.PettingZooParallelEnv):
    """A scenario's formation as a PettingZoo ``ParallelEnv``: agent ``agent_i`` commands
    robot i and sees its local observation (its own slot error, the reference velocity, its
    neighbours and obstacles within ``sensing_range``; layout in
    :mod:`mjformation.envs.core`); its reward is its share of the team's reward.

    Arguments as for :class:`~mjformation.envs.team.FormationEnv` (no ``observation``). A
    contact with ``terminate_on_contact``, or a physics divergence, terminates every agent;
    the scenario's last step truncates every agent. ``infos[agent]`` holds the team's reward
    terms and, when filtered, the safety entries (the filter acts on the whole team). An
    agent missing from ``step``'s actions commands zero. ``state()`` is the team's
    observation (``state_space``), for centralised critics.
    """

    metadata = {"name": "mjformation_formation_v0", "render_modes": ["rgb_array"],
                "render_fps": 10, "is_parallelizable": True}

    def __init__(self, scenario: Scenario | str | Path, *, render_mode: str | None = None,
                 render_width: int | None = None, render_height: int | None = None,
                 **options: Any):
        core = self._build("FormationParallelEnv", ("pettingzoo", "gymnasium"), scenario,
                           render_mode, render_width, render_height, options)
        self.possible_agents = [f"agent_{i}" for i in range(core.n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        spaces = _deps.spaces
        self._action_space = spaces.Box(-core.action_bound, core.action_bound,
                                        shape=(core.d,), dtype=np.float32)
        self._observation_space = spaces.Box(-np.inf, np.inf, shape=(core.local_size,),
                                             dtype=np.float32)
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(core.team_size,),
                                      dtype=np.float32)
        self._rng = np.random.default_rng()

    # the same space object for every agent (PettingZoo's API test asks for that)
    def observation_space(self, agent: str):
        return self._observation_space

    def action_space(self, agent: str):
        return self._action_space

    def _split(self, local: np.ndarray) -> dict[str, np.ndarray]:
        return {a: local[i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            run_seed = int(seed)
        else:
            run_seed = int(self._rng.integers(2**31 - 1))
        self.core.reset(run_seed)
        self.agents = list(self.possible_agents)
        infos = {a: {"run_seed": run_seed} for a in self.agents}
        return self._split(self.core.local_observations()), infos

    def step(self, actions: dict[str, np.ndarray]):
        core = self.core
        if not self.agents:
            raise RuntimeError("the episode is over; call reset()")
        u = np.zeros((core.n, core.d))
        for agent, a in actions.items():
            u[self._index[agent]] = np.asarray(a, float).reshape(core.d)
        _, info, error = core.step(u)
        rewards, entries = core.agent_terms(info)
        if error:
            entries["physics_error"] = error
        terminated = bool(error) or (core.terminate_on_contact and core.contact(info))
        truncated = not terminated and info is not None and info.done
        agents = self.agents
        obs = self._split(core.local_observations())
        out = ({a: obs[a] for a in agents},
               {a: float(rewards[self._index[a]]) for a in agents},
               {a: terminated for a in agents}, {a: truncated for a in agents},
               {a: dict(entries) for a in agents})
        if terminated or truncated:
            self.agents = []
        return out

    def state(self) -> np.ndarray:
        """The team's observation (the global state, as FormationEnv observes it)."""
        return self.core.team_observation()
