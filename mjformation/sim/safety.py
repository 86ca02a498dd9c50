"""The safety filter as a library object built from a scenario: ``SafetyFilter(scenario)``.

    f = SafetyFilter(scenario)            # the scenario's ``safety:`` section, or defaults
    u, info = f.filter(obs, u_nom)        # obs: an Observation (e.g. Simulation's)

The agent model and the obstacles are the ones :class:`~mjformation.sim.simulation.Simulation`
builds from the same scenario; the QP is :class:`~mjformation.controllers.safety.CbfSafetyFilter`
(maths in :mod:`mjformation.controllers.safety`, docs/safety.md).
"""

from __future__ import annotations

import numpy as np

from mjformation.controllers.safety import CbfSafetyFilter, SafetyFilterParams, SafetyInfo
from mjformation.core.config import Scenario
from mjformation.core.dynamics import agent_model
from mjformation.core.types import Observation
from mjformation.scenario.obstacles import obstacles_from_configs


class SafetyFilter:
    """The CBF filter of ``scenario``'s agents and obstacles.

    params: default the scenario's ``safety:`` section (``Scenario.safety``), else the
    defaults of :class:`SafetyFilterParams`. ``filter(obs, u_nom)`` -> (u (N, d), info):
    u_nom (N, d) in the agents' command units (acceleration [units/s^2] for double,
    velocity [units/s] for single integrators). ``reset()`` before a new run.
    """

    def __init__(self, scenario: Scenario, params: SafetyFilterParams | None = None):
        self.scenario = scenario
        self.params = params or getattr(scenario, "safety", None) or SafetyFilterParams()
        self.model = agent_model(scenario.agents, scenario.sim.control_period)
        self.obstacles = obstacles_from_configs(scenario.obstacles, scenario.agents.dim)
        self.filter_ = CbfSafetyFilter(self.model, self.obstacles, self.params)
        self.kind = self.filter_.kind

    def reset(self) -> None:
        self.filter_.reset()

    def filter(self, obs: Observation, u_nom: np.ndarray) -> tuple[np.ndarray, SafetyInfo]:
        """(u (N, d), :class:`SafetyInfo`): the safe command nearest to u_nom."""
        return self.filter_.filter(obs, u_nom, self.kind)
