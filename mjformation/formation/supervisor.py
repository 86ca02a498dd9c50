"""The supervisor: runs a hybrid :class:`~mjformation.formation.automaton.Automaton` on the
observations, once per control step.

Events: the guards of the current vertex's outgoing edges are evaluated in order and the first
that fires is taken. An event that comes before the vertex's dwell time has elapsed is deferred
(logged with ``deferred: true``) and taken as soon as t - t_enter >= dwell. Log entries:
``{step, t, label, from, to, guard, deferred, guard_t}``.

Slots: at a switch at t_s the offsets blend from their value F at the switch to the new
vertex's target O(t) over T = transition_time [s],

    O_b(t) = F + s(tau) (O(t) - F),   tau = (t - t_s) / T,   s = 10 tau^3 - 15 tau^4 + 6 tau^5

(rest to rest, C2), with the first two time derivatives of O_b in the reference velocities and
accelerations. ``assignment: nearest`` re-assigns agents to slots at the switch (minimum sum of
squared distances within each group, so the straight blend paths do not cross: Turpin et al.,
CAPT). ``neighbours`` (N, N) is 1 within a split group and 0 across.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mjformation.core.types import RefSample
from mjformation.formation.automaton import (
    BASE,
    DISMISSED,
    SHAPE,
    Automaton,
    Edge,
    Vertex,
    shape_links,
)
from mjformation.formation.guards import GuardContext
from mjformation.formation.shapes import nearest_assignment


@dataclass(frozen=True)
class SupervisorOutput:
    """reference: the slots for this step; mode: the current vertex; active (N,): agents that
    hold a shape; neighbours: (N, N) interaction mask (1 within a split sub-group, 0 across) or
    None (every pair); events: log entries produced at this step."""

    reference: RefSample
    mode: str
    active: np.ndarray
    neighbours: np.ndarray | None
    events: list[dict[str, Any]]


def smoothstep5(tau: float) -> tuple[float, float, float]:
    """(s, ds/dtau, d2s/dtau2) of s = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] (C2, rest to
    rest), clamped outside."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - tau) ** 2,
            60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau))


class Supervisor:
    """Runs an :class:`Automaton` on the observations: fires guarded events, keeps the dwell
    time, blends the slots between shapes and says who holds a shape and who interacts.

    Call :meth:`update` once per control step (step 0 first).
    """

    def __init__(self, automaton: Automaton):
        self.automaton = automaton
        self.n, self.dim = automaton.n_agents, automaton.dim
        self._assign: dict[str, np.ndarray] = {}
        self._masks: dict[str, np.ndarray | None] = {}
        for name, v in automaton.vertices.items():
            self._assign[name] = self._index_assignment(v)
            if v.split:
                M = np.zeros((self.n, self.n))
                for g in v.groups:
                    a = np.asarray(g.agents)
                    M[np.ix_(a, a)] = 1.0
                np.fill_diagonal(M, 0.0)
                self._masks[name] = M
            else:
                self._masks[name] = None
        self.reset()

    def reset(self) -> None:
        self.mode = self.automaton.initial
        self.t_enter = 0.0
        self.events: list[dict[str, Any]] = []
        self._pending: tuple[Edge, str, float] | None = None
        self._manual: Edge | None = None
        self._blend: tuple[float, float, np.ndarray] | None = None  # (start, T, from offsets)
        self._direction = np.zeros(self.dim)
        self._direction[0] = 1.0
        self._heading = 0.0
        self._base_offsets: np.ndarray | None = None
        self._starts: dict[int, np.ndarray] = {}  # group -> s_g of its own path (this vertex)
        self._started = False

    # ------------------------------------------------------------------ slot bookkeeping
    def _index_assignment(self, v: Vertex) -> np.ndarray:
        """slot index (into the vertex's stacked slots) of each agent, index order."""
        out = np.zeros(self.n, int)
        start = 0
        for g in v.groups:
            out[np.asarray(g.agents)] = start + np.arange(len(g.agents))
            start += len(g.agents)
        return out

    @staticmethod
    def _stacked(v: Vertex) -> np.ndarray:
        return np.vstack([g.slots for g in v.groups])

    def _rotation(self, v: Vertex) -> np.ndarray:
        R = np.eye(self.dim)
        if v.align:
            c, s = np.cos(self._heading), np.sin(self._heading)
            R[:2, :2] = [[c, -s], [s, c]]
        return R

    def _enter(self, v: Vertex, base: RefSample) -> None:
        """Entering v: the start s_g of every group with its own path (module docstring)."""
        R = self._rotation(v)
        self._starts = {}
        for k, g in enumerate(v.groups):
            if g.path is not None:
                self._starts[k] = np.asarray(base.centre, float) + R @ g.center_offset \
                    if g.path.relative else np.zeros(self.dim)

    def _group_paths(self, v: Vertex, t: float, base: RefSample, O: np.ndarray,
                     dO: np.ndarray, ddO: np.ndarray, R: np.ndarray, omega: float) -> None:
        """Overwrite (in place) the offsets of the groups with their own path:
        O = c_g(tau) + R (o - center_offset) - c(t), and its first two time derivatives."""
        tau = np.array([t - self.t_enter])
        cv = np.asarray(base.centre_velocity, float)
        c_acc = base.accelerations.mean(0)
        for k, g in enumerate(v.groups):
            if g.path is None:
                continue
            a = np.asarray(g.agents)
            pos, vel, acc = (x[0] for x in g.path.path.evaluate(tau))
            rel = O[a] - R @ g.center_offset  # R (o - center_offset), per agent of the group
            rot_v = np.zeros_like(rel)
            rot_a = np.zeros_like(rel)
            if v.align and omega != 0.0:
                rot_v[:, 0], rot_v[:, 1] = -omega * rel[:, 1], omega * rel[:, 0]
                rot_a[:, :2] = -omega * omega * rel[:, :2]
            O[a] = self._starts[k] + pos + rel - base.centre
            dO[a] = vel + rot_v - cv
            ddO[a] = acc + rot_a - c_acc

    def _target(self, v: Vertex, base: RefSample, positions: np.ndarray,
                velocities: np.ndarray, omega: float, t: float = 0.0
                ) -> tuple[np.ndarray, ...]:
        """(offsets, d/dt, d2/dt2) (N, d) of vertex v's slots now (no blending); t [s]."""
        if v.kind == BASE:
            c_acc = base.accelerations.mean(0)
            return (base.offsets, base.velocities - base.centre_velocity,
                    base.accelerations - c_acc)
        if v.kind == DISMISSED:
            return (positions - base.centre, velocities - base.centre_velocity,
                    np.zeros_like(positions))
        o = self._stacked(v)[self._assign[v.name]]
        R = self._rotation(v)
        O = o @ R.T
        if not v.align or omega == 0.0:
            dO, ddO = np.zeros_like(O), np.zeros_like(O)
        else:
            # d/dt R(theta) o = omega R S o, S the +90 deg turn in the xy plane (omega'
            # neglected)
            SO = np.zeros_like(O)
            SO[:, 0], SO[:, 1] = -O[:, 1], O[:, 0]
            SSO = np.zeros_like(O)
            SSO[:, :2] = -O[:, :2]
            dO, ddO = omega * SO, omega * omega * SSO
        if self._starts:
            self._group_paths(v, t, base, O, dO, ddO, R, omega)
        return O, dO, ddO

    def _nearest(self, v: Vertex, rel: np.ndarray) -> None:
        """Re-assign v's slots within each group to the agents' current offsets rel (N, d)."""
        assign = self._index_assignment(v).copy()
        R = self._rotation(v)
        start = 0
        for g in v.groups:
            a = np.asarray(g.agents)
            if g.assignment == "nearest" and len(a) > 1:
                perm = nearest_assignment(rel[a], g.slots @ R.T)
                assign[a] = start + perm
            start += len(a)
        self._assign[v.name] = assign

    # ------------------------------------------------------------------ events
    def fire(self, label: str) -> bool:
        """Request the event ``label`` from the current vertex now (outside the guards);
        taken at the next :meth:`update` (respecting the dwell). False if no such edge."""
        for e in self.automaton.outgoing(self.mode):
            if e.label == label:
                self._manual = e
                return True
        return False

    def _log(self, step: int, t: float, e: Edge, why: str, deferred: bool,
             guard_t: float) -> dict[str, Any]:
        entry = {"step": int(step), "t": float(t), "label": e.label, "from": e.source,
                 "to": e.target, "guard": why, "deferred": bool(deferred),
                 "guard_t": float(guard_t)}
        self.events.append(entry)
        return entry

    # ------------------------------------------------------------------ the step
    def update(self, step: int, t: float, positions: np.ndarray, velocities: np.ndarray,
               obstacles: Sequence[Any], base: RefSample) -> SupervisorOutput:
        """Evaluate the guards of the current vertex, switch if one fires (after the dwell),
        and return this step's slots, mode, active agents, interaction mask and new events."""
        auto = self.automaton
        positions = np.asarray(positions, float)
        velocities = np.asarray(velocities, float)
        cv = np.asarray(base.centre_velocity, float)
        speed = float(np.linalg.norm(cv))
        omega = 0.0
        if speed > 1e-9:
            self._direction = cv / speed
            self._heading = float(np.arctan2(cv[1], cv[0]))
            ca = base.accelerations.mean(0)
            omega = float((cv[0] * ca[1] - cv[1] * ca[0]) / (cv[0] ** 2 + cv[1] ** 2)) \
                if cv[0] ** 2 + cv[1] ** 2 > 1e-12 else 0.0
        if not self._started:
            self._started = True
            self.t_enter = t
            v0 = auto.vertices[self.mode]
            if v0.kind == SHAPE:
                self._nearest(v0, positions - base.centre)
            self._enter(v0, base)
        new: list[dict[str, Any]] = []
        v = auto.vertices[self.mode]
        active = np.ones(self.n, bool) if v.kind != DISMISSED else np.zeros(self.n, bool)
        centre = positions[active].mean(0) if active.any() else positions.mean(0)
        target = self._target(v, base, positions, velocities, omega, t)
        ctx = GuardContext(t, t - self.t_enter, positions, velocities, centre,
                           self._direction, obstacles, target[0])
        take: tuple[Edge, str, float, bool] | None = None
        manual = self._manual
        if self._pending is not None:
            e, why, tg = self._pending
            if t - self.t_enter >= v.dwell - 1e-9:
                take = (e, why, tg, True)
        elif manual is not None:
            self._manual = None
            take = (manual, "manual", t, False)
        else:
            for e in auto.outgoing(self.mode):
                if e.guard is None:
                    continue
                ok, why = e.guard.evaluate(ctx)
                if ok:
                    take = (e, why, t, False)
                    break
        if take is not None:
            e, why, tg, was_deferred = take
            if not was_deferred and t - self.t_enter < v.dwell - 1e-9:
                self._pending = (e, why, tg)
                new.append(self._log(step, t, e, f"{why} (deferred: dwell {v.dwell:g} s, "
                                                 f"{t - self.t_enter:.3f} s in {self.mode})",
                                     True, tg))
            else:
                now = self._offsets(t, target)
                self._pending = None
                self.mode, self.t_enter = e.target, t
                v = auto.vertices[self.mode]
                if v.kind == SHAPE:
                    self._nearest(v, positions - base.centre)
                self._enter(v, base)
                if v.kind == DISMISSED or v.transition_time <= 0:
                    self._blend = None
                else:
                    self._blend = (t, v.transition_time, now[0].copy())
                new.append(self._log(step, t, e, why, False, tg))
                target = self._target(v, base, positions, velocities, omega, t)
                active = np.ones(self.n, bool) if v.kind != DISMISSED else \
                    np.zeros(self.n, bool)
        O, dO, ddO = self._offsets(t, target)
        c_acc = base.accelerations.mean(0)
        ref = RefSample(positions=base.centre + O, velocities=base.centre_velocity + dO,
                        accelerations=c_acc + ddO, centre=np.asarray(base.centre, float),
                        centre_velocity=cv, offsets=O)
        if v.kind == BASE:
            self._base_offsets = np.asarray(base.offsets, float)
        return SupervisorOutput(ref, self.mode, active, self._masks[self.mode], new)

    def _offsets(self, t: float, target: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """The slots now: the target blended from the offsets at the last switch."""
        O, dO, ddO = target
        if self._blend is None:
            return O, dO, ddO
        start, T, F = self._blend
        tau = (t - start) / T
        if tau >= 1.0:
            self._blend = None
            return O, dO, ddO
        s, ds, dds = smoothstep5(tau)
        diff = O - F
        return (F + s * diff, (ds / T) * diff + s * dO,
                (dds / T**2) * diff + (2.0 * ds / T) * dO + s * ddO)

    # ------------------------------------------------------------------ drawing
    def links(self, mode: str) -> list[tuple[int, int]]:
        """Formation links (agent i, agent j) of vertex ``mode`` with its latest assignment,
        for drawing: the shape's edges within each group; none when dismissed."""
        v = self.automaton.vertices.get(mode)
        if v is None or v.kind == DISMISSED:
            return []
        if v.kind == BASE:
            return list(shape_links(self._base_offsets)) if self._base_offsets is not None \
                else [(i, (i + 1) % self.n) for i in range(self.n)] if self.n > 1 else []
        assign = self._assign[mode]
        owner = np.empty(self.n, int)
        owner[assign] = np.arange(self.n)  # agent holding each stacked slot
        out, start = [], 0
        for g in v.groups:
            for a, b in g.links:
                i, j = int(owner[start + a]), int(owner[start + b])
                out.append((min(i, j), max(i, j)))
            start += len(g.agents)
        return out
