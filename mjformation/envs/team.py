"""The Gymnasium environment over the whole team (``mjformation/Formation-v0``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mjformation.core.config import Scenario
from mjformation.envs import _deps
from mjformation.envs.core import EnvParts

OBSERVATIONS = ("team", "local")


class FormationEnv(EnvParts, _deps.GymEnv):
    """A scenario's formation as one ``gymnasium.Env``: the action is every agent's command.

    Args (all but ``scenario`` keywords):
        scenario: a :class:`~mjformation.core.config.Scenario`, a scenario file or a built-in
            scene name (``mjformation list``); ``overrides`` as in ``load_scenario``
            (``{"sim.steps": 100}``; names and files only).
        plant: ``mujoco`` or ``linear`` (default the scenario's).
        render_mode: None or ``rgb_array`` (``render()`` returns the frame
            ``Simulation.render`` draws, ``render_width`` x ``render_height`` px, default
            the scenario's ``render`` section).
        scale_actions: the action box is [-1, 1] per component, multiplied by
            ``agents.max_input`` (else the box is [-max_input, max_input], unscaled).
            Actions outside the box are clipped; a NaN action brakes (a recorded fallback).
        observation: ``team`` (one flat vector, see :mod:`mjformation.envs.core`) or
            ``local`` (an (N, local size) array, one row per agent: the observations of
            :class:`~mjformation.envs.parallel.FormationParallelEnv`, for a shared policy).
        sensing_range: obstacles (surface distance) and neighbours (centre distance) closer
            than this appear in the observation [units]; ``inf`` for all.
        max_obstacles: obstacle slots per agent (default: the scenario's obstacle count); a
            scenario with more obstacle geometries than this is refused.
        max_neighbours: neighbour slots per agent in local observations (default N - 1).
        formation_weight, control_weight, contact_weight: w_f, w_u, w_c of the reward.
        terminate_on_contact: end the episode (``terminated``) on any contact.
        safety_filter: True filters every command with the scenario's ``safety`` section
            (default parameters if it has none), a ``SafetyFilterParams`` with those,
            False never filters, None (default) does what the scenario says.

    ``step`` returns (observation, reward, terminated, truncated, info); ``truncated`` is
    True after the scenario's ``sim.steps``; ``terminated`` on a contact (if asked) or a
    physics divergence (``info["physics_error"]``). ``info`` holds the reward's terms
    (``formation_cost``, ``control_cost``, ``contact_cost``), ``formation_error`` (the
    stacked slot error [units]), ``agent_rewards`` (N,), the contact counts of the step, the
    command's status and, when filtered, ``safety_intervened``, ``safety_correction``,
    ``safety_relaxed``, ``safety_fallback``, ``safety_slack``, ``safety_status``.
    ``reset(seed=s)`` starts the run ``Simulation.reset(s)`` starts (random starts, noise);
    ``reset()`` without a seed draws the run seed from the environment's generator.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: Scenario | str | Path, *, render_mode: str | None = None,
                 observation: str = "team", render_width: int | None = None,
                 render_height: int | None = None, **options: Any):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation = {observation!r}: must be one of "
                             f"{', '.join(OBSERVATIONS)}")
        core = self._build("FormationEnv", ("gymnasium",), scenario, render_mode,
                           render_width, render_height, options)
        self.observation_kind = observation
        spaces = _deps.spaces
        self.action_space = spaces.Box(-core.action_bound, core.action_bound,
                                       shape=(core.n, core.d), dtype=np.float32)
        shape = (core.team_size,) if observation == "team" else (core.n, core.local_size)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)
        self._encode = (core.team_observation if observation == "team"
                        else core.local_observations)

    def encode(self, observation) -> np.ndarray:
        """This environment's observation of a Simulation ``Observation`` of the same
        scenario (for example one of a run with the ``mpc`` controller, to imitate it)."""
        return self._encode(observation)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        run_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self.core.reset(int(run_seed))
        return self._encode(), {"run_seed": int(run_seed)}

    def step(self, action):
        core = self.core
        _, info, error = core.step(action)
        rewards, entries = core.agent_terms(info)
        entries["agent_rewards"] = rewards
        terminated = bool(error) or (core.terminate_on_contact and core.contact(info))
        if error:
            entries["physics_error"] = error
        truncated = not terminated and info is not None and info.done
        return self._encode(), float(rewards.sum()), terminated, truncated, entries
