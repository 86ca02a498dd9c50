"""What both learning environments share: one :class:`~mjformation.sim.simulation.Simulation`
driven by the caller's command, the observation encodings and the reward terms.

Observations (float32, every quantity in the scenario's units; d the dimension, N agents,
K = ``max_obstacles`` slots, M = ``max_neighbours`` slots; a slot not filled is all zeros,
its last entry, the *present* flag, 0):

* team (:class:`~mjformation.envs.team.FormationEnv`), one flat vector::

    [ p_i - r_i (N*d) | v_i - rdot_i (N*d) | c_dot (d) | obstacle slots (N*K*(d+1)) ]

* local (one row per agent: :class:`~mjformation.envs.parallel.FormationParallelEnv`)::

    [ p_i - r_i (d) | v_i - rdot_i (d) | c_dot (d) | neighbour slots (M*(3d+1))
      | obstacle slots (K*(d+1)) ]

p_i, v_i: agent i's position and velocity; r_i, rdot_i: its slot and the slot's velocity;
c_dot: the reference (formation centre) velocity. An obstacle slot is (q - p_i, 1) with q
the nearest surface point of an obstacle whose surface is within ``sensing_range`` of p_i,
nearest first. A neighbour slot is (p_j - p_i, v_j - v_i, (p_j - p_i) - (r_j - r_i), 1) for
another agent within ``sensing_range`` (centre to centre), nearest first.

Rewards, per agent i (the team's reward is their sum), after the step::

    r_i = -( w_f |p_i - r_i|^2  +  w_u |u_i|^2 / u_max^2  +  w_c contact_i )

u_i the command applied (after the safety filter, if any), u_max = ``agents.max_input``,
contact_i = 1 when agent i's ball overlaps an obstacle's surface or another agent's ball.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mjformation.api import load_scenario
from mjformation.controllers.base import Controller
from mjformation.controllers.safety import SafetyFilterParams
from mjformation.core.config import Scenario
from mjformation.core.errors import PhysicsError
from mjformation.core.types import ACCELERATION, VELOCITY, Command, Observation, SolveInfo
from mjformation.envs import _deps, _kernels
from mjformation.geometry.queries import ObstacleSet
from mjformation.sim.simulation import Simulation, StepInfo

#: the agent dynamics an environment drives, and the command kind of each
DYNAMICS = {"double_integrator": ACCELERATION, "single_integrator": VELOCITY}
#: the fields of the filter's SafetyInfo copied into ``info`` as ``safety_<field>``
SAFETY_FIELDS = ("intervened", "correction", "relaxed", "fallback", "slack", "status")


def safety_available() -> bool:
    """Whether this Simulation filters commands itself (``StepInfo.safety``)."""
    return "safety" in {f.name for f in dataclasses.fields(StepInfo)}


@dataclass(frozen=True)
class _NoParams:
    """The caller's command has no parameters."""


class CallerCommand(Controller):
    """The Simulation's controller while an environment acts: the environment always passes
    the command, so this only names the command kind (and brakes to zero if ever called)."""

    name = "env"
    dynamics = tuple(DYNAMICS)
    Params = _NoParams

    def __init__(self, kind: str):
        super().__init__()
        self.command_kind = kind

    def reset(self, setup) -> None:
        self._zero = np.zeros((setup.model.n_agents, setup.model.dim))

    def __call__(self, obs: Observation) -> Command:
        return Command(u=self._zero.copy(), kind=self.command_kind,
                       info=SolveInfo(message="env: no action"))


def _fail(argument: str, message: str, value: Any) -> None:
    raise ValueError(f"{argument} = {value!r}: {message}")


def _check_weight(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        _fail(name, "must be a number", value)
    if not (math.isfinite(value) and value >= 0):
        _fail(name, "must be finite and >= 0", value)
    return value


def _check_count(name: str, value: Any, low: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        _fail(name, f"must be an integer >= {low}", value)
    return int(value)


class FormationCore:
    """One scenario's Simulation plus the encodings; the environments wrap one of these.

    Arguments as for :class:`~mjformation.envs.team.FormationEnv` (which documents them).
    """

    def __init__(self, scenario: Scenario | str | Path, *, overrides=None,
                 plant: str | None = None, scale_actions: bool = True,
                 sensing_range: float = 10.0, max_obstacles: int | None = None,
                 max_neighbours: int | None = None, formation_weight: float = 1.0,
                 control_weight: float = 0.01, contact_weight: float = 10.0,
                 terminate_on_contact: bool = False,
                 safety_filter: bool | SafetyFilterParams | None = None):
        if isinstance(scenario, Scenario):
            if overrides:
                _fail("overrides", "only apply to a scenario name or file", overrides)
            sc = scenario
        elif isinstance(scenario, (str, Path)):
            sc = load_scenario(scenario, overrides=overrides)  # ScenarioError on bad input
        else:
            _fail("scenario", "must be a Scenario, a file or a built-in scene name",
                  scenario)
        if sc.agents.dynamics not in DYNAMICS:
            _fail("agents.dynamics", f"an environment drives {', '.join(DYNAMICS)} agents",
                  sc.agents.dynamics)
        self.sensing_range = float(sensing_range) if not isinstance(sensing_range, bool) \
            else math.nan
        if not self.sensing_range > 0:
            _fail("sensing_range", "must be > 0 (inf for everything)", sensing_range)
        self.weights = (_check_weight("formation_weight", formation_weight),
                        _check_weight("control_weight", control_weight),
                        _check_weight("contact_weight", contact_weight))
        self.scale_actions = bool(scale_actions)
        self.terminate_on_contact = bool(terminate_on_contact)
        sc = self._with_safety(sc, safety_filter)
        self.scenario = sc
        self.sim = Simulation(sc, controller=CallerCommand(DYNAMICS[sc.agents.dynamics]),
                              plant=plant)
        self.filtered = sc.safety is not None
        n, d = sc.agents.count, sc.agents.dim
        self.n, self.d = n, d
        self.obstacles = tuple(self.sim.obstacles)
        n_obs = len(self.obstacles)
        if max_obstacles is None:
            max_obstacles = n_obs
        self.k = _check_count("max_obstacles", max_obstacles)
        if n_obs > self.k:
            _fail("max_obstacles", f"the scenario {sc.name!r} has {n_obs} obstacle "
                  f"geometries, more than the observation holds", max_obstacles)
        self.m = _check_count("max_neighbours", n - 1 if max_neighbours is None
                              else max_neighbours)
        self.max_input = float(sc.agents.max_input)
        self.radius = float(sc.agents.radius)
        self._oset = ObstacleSet(self.obstacles, d) if n_obs else None
        self._moving = any(np.any(ob.velocity) for ob in self.obstacles)
        self.team_size = 2 * n * d + d + n * self.k * (d + 1)
        self.local_size = 3 * d + self.m * (3 * d + 1) + self.k * (d + 1)
        self.action_bound = 1.0 if self.scale_actions else self.max_input
        self._zeros = np.zeros((n, d))  # the command of a step that did not happen
        self._no_sd, self._no_g = np.zeros((n, 0)), np.zeros((n, 0, d))
        self.obs: Observation | None = None

    @staticmethod
    def _with_safety(sc: Scenario, safety_filter) -> Scenario:
        """The scenario with the filter asked for (None keeps the scenario's own)."""
        if safety_filter is None:
            return sc
        if safety_filter is False:
            return sc.replace(safety=None) if sc.safety is not None else sc
        if isinstance(safety_filter, SafetyFilterParams):
            params = safety_filter
        elif safety_filter is True:
            params = sc.safety or SafetyFilterParams()
        else:
            _fail("safety_filter", "must be True, False, None or a SafetyFilterParams",
                  safety_filter)
        if not safety_available():
            _fail("safety_filter", "this mjformation's Simulation has no safety filter "
                  "(StepInfo.safety)", safety_filter)
        return sc.replace(safety=params)

    # ------------------------------------------------------------------ loop
    def reset(self, seed: int) -> Observation:
        self.obs = self.sim.reset(seed=seed)
        self._geometry(self.obs)
        return self.obs

    def step(self, action: np.ndarray) -> tuple[Observation, StepInfo | None, str]:
        """Apply ``action`` (N, d) (clipped to the action box, scaled by max_input when
        ``scale_actions``); (observation, StepInfo or None, physics error message or "")."""
        a = np.asarray(action, dtype=float).reshape(self.n, self.d)
        u = _kernels.command(a, self.action_bound,
                             self.max_input if self.scale_actions else 1.0)
        try:
            self.obs, info = self.sim.step(u)
        except PhysicsError as exc:  # the run is over; the last state stays observed
            return self.obs, None, str(exc)
        self._geometry(self.obs)
        return self.obs, info, ""

    def _geometry(self, obs: Observation) -> None:
        """Distances at the current state, shared by observations, contacts and rewards."""
        p = obs.positions
        if self._oset is not None:
            if self._moving:
                self._oset.refresh(obs.obstacles)
            sd, g = self._oset.distance_gradient(p)                  # (N, L), (N, L, d)
        else:
            sd, g = self._no_sd, self._no_g
        self.obstacle_slots, self.contacts, self._dist = _kernels.geometry(
            p, sd, g, self.radius, self.sensing_range, self.k)

    # ------------------------------------------------------------------ encodings
    def _adopt(self, obs: Observation | None) -> Observation:
        if obs is not None and obs is not self.obs:
            self._geometry(obs)
            self.obs = obs
        return self.obs

    def team_observation(self, obs: Observation | None = None) -> np.ndarray:
        """The team's flat observation of ``obs`` (default the current one)."""
        obs = self._adopt(obs)
        ref = obs.reference
        return _kernels.team(obs.positions, obs.velocities, ref.positions, ref.velocities,
                             np.asarray(ref.centre_velocity, float), self.obstacle_slots)

    def local_observations(self, obs: Observation | None = None) -> np.ndarray:
        """(N, local size) one local observation per agent of ``obs`` (default current)."""
        obs = self._adopt(obs)
        ref = obs.reference
        return _kernels.local(obs.positions, obs.velocities, ref.positions, ref.velocities,
                              np.asarray(ref.centre_velocity, float), self._dist,
                              self.obstacle_slots, self.m, self.sensing_range)

    # ------------------------------------------------------------------ rewards
    def agent_terms(self, info: StepInfo | None) -> tuple[np.ndarray, dict[str, Any]]:
        """(per-agent rewards (N,), info entries) of the step just taken."""
        obs = self.obs
        w_f, w_u, w_c = self.weights
        u = info.command.u if info is not None else self._zeros
        inv = 1.0 / self.max_input ** 2
        rewards, f_sum, u_sum, c_sum = _kernels.rewards(
            obs.positions, obs.reference.positions, np.asarray(u, float), self.contacts, w_f,
            w_u * inv, w_c)
        entries: dict[str, Any] = {
            "formation_error": math.sqrt(f_sum),
            "formation_cost": w_f * f_sum,
            "control_cost": w_u * inv * u_sum,
            "contact_cost": w_c * c_sum,
            "agent_contacts": int(c_sum),
        }
        if info is not None:
            entries["contacts_agent_obstacle"] = info.contacts_agent_obstacle
            entries["contacts_agent_agent"] = info.contacts_agent_agent
            entries["command_status"] = info.command.info.status
            if self.filtered:
                safety = getattr(info, "safety", None)  # the filter's SafetyInfo
                for name in SAFETY_FIELDS:
                    value = getattr(safety, name, None)
                    entries[f"safety_{name}"] = value if value is not None else _NONE[name]
        return rewards, entries

    def contact(self, info: StepInfo | None) -> bool:
        """Any contact this step: overlapping balls now, or a MuJoCo contact in a substep."""
        if self.contacts.any():
            return True
        return info is not None and (info.contacts_agent_obstacle + info.contacts_agent_agent
                                     > 0)

    def render(self, width: int | None, height: int | None) -> np.ndarray:
        return self.sim.render(width=width, height=height)

    def close(self) -> None:
        self.sim.close()


class EnvParts:
    """What both environments share: building the core, ``sim``, ``filtered``, rendering."""

    metadata: dict[str, Any] = {}

    def _build(self, what: str, packages: tuple[str, ...], scenario, render_mode,
               render_width, render_height, options: dict[str, Any]) -> FormationCore:
        for package in packages:
            _deps.require(what, package)
        if render_mode not in (None, "rgb_array"):
            _fail("render_mode", "must be None or 'rgb_array'", render_mode)
        self.core = FormationCore(scenario, **options)
        self.scenario = self.core.scenario
        self.render_mode = render_mode
        self._size = (render_width, render_height)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.core.sim.dt, 6)}
        return self.core

    @property
    def sim(self) -> Simulation:
        """The underlying Simulation (read it; do not step it behind the env's back)."""
        return self.core.sim

    @property
    def filtered(self) -> bool:
        """Whether every action goes through the safety filter."""
        return self.core.filtered

    def render(self):
        if self.render_mode is None:
            return None
        return self.core.render(*self._size)

    def close(self):
        self.core.close()


#: what a safety entry holds when the filter reported nothing that step
_NONE = {"intervened": False, "correction": 0.0, "relaxed": False, "fallback": False,
         "slack": 0.0, "status": ""}
