"""The CBF safety filter (:class:`CbfSafetyFilter`) and a controller wrapped by it
(:class:`SafetyFilteredController`); the QP is in :mod:`.layout`, the maths in the package
docstring."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mjformation.controllers.barriers import ObstacleTable, PairPattern
from mjformation.controllers.base import Controller
from mjformation.controllers.safety.layout import FilterLayout, FilterValues
from mjformation.controllers.safety.params import SafetyFilterParams, check_safety_params
from mjformation.core.trajectory import Trajectory
from mjformation.core.types import (
    ACCELERATION,
    FALLBACK,
    RELAXED,
    SOLVED,
    VELOCITY,
    AgentModel,
    Command,
    ControlSetup,
    Observation,
)
from mjformation.qp.braking import braking_input
from mjformation.qp.osqp import OsqpQp, osqp_settings

#: SafetyInfo.status of a nominal input that already met every row
PASSED = "passed"
#: |u - u_nom|_inf above this (relative to max(1, |u_nom|_inf)) counts as an intervention
INTERVENTION_TOL = 1e-9


@dataclass(slots=True)
class SafetyInfo:
    """What the filter did in one step.

    intervened: u differs from u_nom (|u - u_nom|_inf > 1e-9 max(1, |u_nom|_inf));
    correction: |u - u_nom|_2 over all agents [command units]; relaxed: barrier rows needed
    slack; fallback: the braking input was returned; slack: the largest slack [units];
    status: ``passed`` (u_nom met every row), ``solved``, ``relaxed`` or ``fallback``;
    solve_time [s] (thread CPU time of the whole filter call); violation: worst violation of
    the hard rows by the returned u (recomputed from the rows).
    """

    intervened: bool = False
    correction: float = 0.0
    relaxed: bool = False
    fallback: bool = False
    slack: float = 0.0
    status: str = PASSED
    solve_time: float = 0.0
    violation: float = 0.0


class CbfSafetyFilter:
    """u = argmin |u - u_nom|^2 over the hard rows of :class:`FilterLayout`, relaxed, then
    braking (see the package docstring).

    model: the agents' discrete model (double or single integrator); obstacles: Obstacle
    objects at t = 0 (each step's moved copies come with the observation); params: the
    scenario's ``safety:`` section. ``filter(obs, u_nom (N, d), kind)`` -> (u (N, d),
    :class:`SafetyInfo`); ``kind`` must be the model's command kind (acceleration for double,
    velocity for single integrators).
    """

    def __init__(self, model: AgentModel, obstacles: Sequence[Any],
                 params: SafetyFilterParams | None = None):
        self.model = model
        self.params = params = params if params is not None else SafetyFilterParams()
        check_safety_params(params)
        if model.dynamics not in ("double_integrator", "single_integrator"):
            raise ValueError(f"the safety filter takes double or single integrators, not "
                             f"{model.dynamics}")
        self.kind = VELOCITY if model.dynamics == "single_integrator" else ACCELERATION
        self._obstacles0 = tuple(obstacles)
        self.reset()

    def reset(self) -> None:
        """Forget the previous run (active set, OSQP problems, the pair pattern)."""
        m, prm = self.model, self.params
        self.table = ObstacleTable.build(self._obstacles0, m.dim, m.radius, prm.backoff,
                                         prm.obstacle_margin)
        self._obstacles_ref: Any = self._obstacles0
        self.layout: FilterLayout | None = None
        self.rebuilds = 0
        self._full = not prm.agent_barriers or m.n_agents <= prm.all_pairs_max_agents
        if self._full:
            self._build(PairPattern(m.n_agents))
        self.last_values: FilterValues | None = None

    def _build(self, pairs: PairPattern) -> None:
        self.layout = FilterLayout(self.model, self.params, self.table, pairs)
        self._qps: list[OsqpQp | None] = [None, None]
        self._guess: np.ndarray | None = None
        self._settings = osqp_settings(eps_abs=1e-5, eps_rel=1e-5, max_iter=self.params.max_iter)

    def _pairs(self, p: np.ndarray) -> None:
        lay = self.layout
        if lay is None:  # the range needs a layout: build one from any pattern first
            lay = FilterLayout(self.model, self.params, self.table, PairPattern(1))
        rng, c = lay.range_pair, lay.c_pair
        if self.layout is None or not self.layout.pairs.covers(p, rng, c):
            if self.layout is not None:
                self.rebuilds += 1
            self._build(PairPattern(self.model.n_agents, p, 2.0 * rng, c))

    # ------------------------------------------------------------------ filter
    def filter(self, obs: Observation, u_nom: np.ndarray, kind: str | None = None
               ) -> tuple[np.ndarray, SafetyInfo]:
        """The safe command closest to u_nom (N, d) for the state in ``obs``."""
        t0 = time.thread_time()
        if kind is not None and kind != self.kind:
            raise ValueError(f"the filter takes {self.kind} commands for "
                             f"{self.model.dynamics} agents, not {kind}")
        p = np.asarray(obs.positions, float)
        v = np.asarray(obs.velocities, float)
        un = np.asarray(u_nom, float)
        if un.shape != p.shape or not np.all(np.isfinite(un)):
            un = self._brake(p, v)  # an unusable nominal: filter the braking input instead
        if obs.obstacles is not self._obstacles_ref and self.table.count:
            self.table.refresh(obs.obstacles)
            self._obstacles_ref = obs.obstacles
        if not self._full:
            self._pairs(p)
        lay = self.layout
        assert lay is not None
        vals = lay.values(p, v, un)
        self.last_values = vals
        flat = un.reshape(-1)
        if lay.violation(vals, flat) <= 0.0:
            self._guess = None
            return un.copy(), SafetyInfo(status=PASSED, solve_time=time.thread_time() - t0)
        u, status, slack = self._solve(lay, vals, flat)
        if u is None:
            u, status, slack = self._brake(p, v).reshape(-1), FALLBACK, 0.0
        viol = lay.violation(vals, u)
        diff = u - flat
        corr = float(np.sqrt(diff @ diff))
        tol = INTERVENTION_TOL * max(1.0, float(np.max(np.abs(flat), initial=0.0)))
        info = SafetyInfo(intervened=bool(np.max(np.abs(diff)) > tol), correction=corr,
                          relaxed=status == RELAXED, fallback=status == FALLBACK,
                          slack=slack, status=status, solve_time=time.thread_time() - t0,
                          violation=viol)
        return u.reshape(p.shape), info

    def _brake(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self.kind == VELOCITY:
            return np.zeros_like(p)
        return braking_input(self.model, p, v)

    def _solve(self, lay: FilterLayout, vals: FilterValues, u_nom: np.ndarray
               ) -> tuple[np.ndarray | None, str, float]:
        """(u, status, slack): the active-set guess (the previous step's multipliers, else
        the empty set: its passes add the violated rows), OSQP on the hard QP, OSQP on the
        relaxed QP; (None, ..) when all fail."""
        prm = self.params
        y0 = self._guess if self._guess is not None else np.zeros(lay.m0)
        res = lay.exact.solve(vals.coo, vals.q, vals.l, vals.u, y0, np.inf,
                              prm.active_set_passes)
        if res.status == 0 and res.violation <= 1e-6:
            self._guess = res.y
            return self._clip(lay, res.z), SOLVED, 0.0
        self._guess = None
        sol = self._osqp(0, lay, vals)
        if sol.trusted:
            self._guess = sol.y if sol.polished else None
            return self._clip(lay, sol.x), SOLVED, 0.0
        if lay.n_sl == 0:
            return None, FALLBACK, 0.0
        sol = self._osqp(1, lay, vals)
        if not sol.trusted:
            return None, FALLBACK, 0.0
        u = self._clip(lay, sol.x[: lay.nu])
        if lay.violation(vals, u) <= 0.01 * prm.backoff:
            return u, SOLVED, 0.0  # the slacks stayed at the solver residual
        return u, RELAXED, float(np.max(sol.x[lay.nu:], initial=0.0))

    def _osqp(self, stage: int, lay: FilterLayout, vals: FilterValues) -> Any:
        if stage == 0:
            P, q, l, u, Ax = lay.P0, vals.q, vals.l, vals.u, vals.Ax
            A0 = lay.A0
        else:
            P, q, l, u, Ax = lay.stage1(vals)
            A0 = lay.A1
        qp = self._qps[stage]
        if qp is None:
            A = A0.copy()
            A.data = Ax.copy()
            qp = OsqpQp(P, q, A, l, u, self._settings, coarse_eps=1e-3,
                        backup=self.params.backup_solver)
            self._qps[stage] = qp
        else:
            qp.update(q=q, l=l, u=u, Ax=Ax)
        return qp.solve()

    @staticmethod
    def _clip(lay: FilterLayout, z: np.ndarray) -> np.ndarray:
        """u (nu,) inside the box rows (the solver's residual can leave them by ~1e-6)."""
        box = lay._lu[:, : lay.nu]
        return np.minimum(np.maximum(z[: lay.nu], box[0]), box[1])


class SafetyFilteredController(Controller):
    """A controller whose command is ``inner``'s, filtered by a :class:`CbfSafetyFilter`
    built at :meth:`reset`; same ``name``, ``command_kind`` and ``dynamics`` as ``inner``.
    ``last_info``: the filter's :class:`SafetyInfo` of the latest call."""

    Params = SafetyFilterParams

    def __init__(self, inner: Controller, params: SafetyFilterParams | None = None):
        super().__init__(params if params is not None else SafetyFilterParams())
        self.inner = inner
        self.name = inner.name  # type: ignore[misc]
        self.command_kind = inner.command_kind  # type: ignore[misc]
        self.dynamics = inner.dynamics  # type: ignore[misc]
        self.filter: CbfSafetyFilter | None = None
        self.last_info: SafetyInfo | None = None

    def validate_params(self) -> None:
        check_safety_params(self.params)

    def reset(self, setup: ControlSetup) -> None:
        self.inner.reset(setup)
        self.filter = CbfSafetyFilter(setup.model, setup.obstacles, self.params)

    def __call__(self, obs: Observation) -> Command:
        assert self.filter is not None, "call reset() first"
        cmd = self.inner(obs)
        u, info = self.filter.filter(obs, cmd.u, cmd.kind)
        self.last_info = info
        return Command(u=u, kind=cmd.kind, info=cmd.info)

    def run_metrics(self, trajectory: Trajectory) -> dict[str, Any]:
        return self.inner.run_metrics(trajectory)

