"""Guards: the conditions that fire the hybrid automaton's events.

A guard is evaluated by the supervisor at every control step on a :class:`GuardContext` and
returns (fires, a description with the measured values). The kinds (scenario syntax in
``docs/scenario.md``, section ``automaton``):

* time T: t >= T [s];  after T: t - t_enter >= T [s] (time in the current vertex);
* region (box [low, high] or ball (center, radius)), of centre | any | all: the formation
  centre (mean of the agents) / any agent / all agents inside;
* sense (delta, names): min_i min_l sd_l(p_i) < delta, sd_l the signed (surface) distance of
  obstacle l [units]; a name also matches a trench's ``<name>_left``/``<name>_right`` walls, no
  name: every obstacle;
* gap (lookahead, clearance, samples, names): the free width ahead, w = min_s (t_+(s) + t_-(s))
  with t_+-(s) the ray lengths from c + s u along +-n (u the unit motion direction, n = across(u)
  its in-plane normal, s in [0, lookahead]), is below the current formation's width across the
  motion, max_k(o_k . n) - min_k(o_k . n), plus clearance [units];
* clear (delta, names, passed): every agent farther than delta from the obstacles, and with
  passed each agent's nearest obstacle point q_i lies behind it: (p_i - q_i) . u > 0;
* all / any: the conjunction / disjunction of the parts.

The motion direction u is the unit reference-centre velocity (the last non-zero one).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

GUARD_KINDS = ("time", "after", "region", "sense", "gap", "clear", "all", "any")


@dataclass
class GuardContext:
    """What a guard sees at one control step.

    t [s]; t_in_vertex [s]; positions, velocities (N, d); centre (d,): mean of the agents;
    direction (d,): unit motion direction; obstacles: at t; offsets (N, d): the current
    vertex's target slot offsets (for widths).
    """

    t: float
    t_in_vertex: float
    positions: np.ndarray
    velocities: np.ndarray
    centre: np.ndarray
    direction: np.ndarray
    obstacles: Sequence[Any]
    offsets: np.ndarray


def across(direction: np.ndarray) -> np.ndarray:
    """The unit in-plane normal of a motion direction (d,): 2-D turned +90 deg, 3-D horizontal."""
    if len(direction) == 2:
        return np.array([-direction[1], direction[0]])
    n = np.cross([0.0, 0.0, 1.0], direction)
    if np.linalg.norm(n) < 1e-9:  # vertical motion: any horizontal axis
        return np.array([0.0, 1.0, 0.0])
    return n / np.linalg.norm(n)


def matches_name(obstacle_name: str, names: tuple[str, ...]) -> bool:
    """True if ``obstacle_name`` is one of ``names`` or a part ``<name>_...`` of one (a trench's
    ``<name>_left`` / ``<name>_right`` walls); any name matches an empty ``names``."""
    return not names or any(obstacle_name == n or obstacle_name.startswith(n + "_")
                            for n in names)


class Guard(ABC):
    """A condition that fires an event; ``key`` is its scenario key path (for errors)."""

    key: str = ""

    @abstractmethod
    def evaluate(self, ctx: GuardContext) -> tuple[bool, str]:
        """(fires, a short description with the measured values)."""

    def obstacle_names(self) -> list[tuple[str, str]]:
        """(name, key path) of every obstacle named by this guard."""
        return []

    def _select(self, obstacles: Sequence[Any], names: tuple[str, ...]) -> list[Any]:
        return [ob for ob in obstacles if matches_name(ob.name, names)]


@dataclass
class TimeGuard(Guard):
    at: float
    key: str = ""

    def evaluate(self, ctx):
        return ctx.t >= self.at - 1e-9, f"time t={ctx.t:.3f} >= {self.at:g}"


@dataclass
class AfterGuard(Guard):
    seconds: float
    key: str = ""

    def evaluate(self, ctx):
        return ctx.t_in_vertex >= self.seconds - 1e-9, \
            f"after {ctx.t_in_vertex:.3f} s >= {self.seconds:g} s in the vertex"


@dataclass
class RegionGuard(Guard):
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    center: np.ndarray | None = None
    radius: float = 0.0
    of: str = "centre"
    key: str = ""

    def _inside(self, p: np.ndarray) -> np.ndarray:
        if self.low is not None:
            return np.all((p >= self.low) & (p <= self.high), axis=-1)
        return np.linalg.norm(p - self.center, axis=-1) <= self.radius

    def evaluate(self, ctx):
        if self.of == "centre":
            ok = bool(self._inside(ctx.centre[None])[0])
        elif self.of == "any":
            ok = bool(np.any(self._inside(ctx.positions)))
        else:
            ok = bool(np.all(self._inside(ctx.positions)))
        shape = "box" if self.low is not None else "ball"
        return ok, f"region: {self.of} in the {shape}"


@dataclass
class SenseGuard(Guard):
    delta: float
    names: tuple[str, ...] = ()
    key: str = ""

    def evaluate(self, ctx):
        best, who, what = np.inf, -1, ""
        for ob in self._select(ctx.obstacles, self.names):
            d = ob.signed_distance(ctx.positions)
            k = int(np.argmin(d))
            if d[k] < best:
                best, who, what = float(d[k]), k, ob.name
        ok = best < self.delta
        return ok, (f"sense: agent {who} at {best:.3f} < {self.delta:g} of {what}" if ok else
                    f"sense: nearest {best:.3f} >= {self.delta:g}")

    def obstacle_names(self):
        return [(n, self.key) for n in self.names]


@dataclass
class ClearGuard(Guard):
    delta: float
    names: tuple[str, ...] = ()
    passed: bool = False
    key: str = ""

    def evaluate(self, ctx):
        obs = self._select(ctx.obstacles, self.names)
        if not obs:
            return True, "clear: no obstacle"
        dist = np.array([ob.signed_distance(ctx.positions) for ob in obs])  # (M, N)
        nearest = float(dist.min())
        if nearest <= self.delta:
            return False, f"clear: nearest {nearest:.3f} <= {self.delta:g}"
        if self.passed:
            k = np.argmin(dist, axis=0)  # each agent's nearest obstacle
            q = np.array([obs[m].nearest_point(ctx.positions[i:i + 1])[0]
                          for i, m in enumerate(k)])
            ahead = (ctx.positions - q) @ ctx.direction
            if np.any(ahead <= 0.0):
                return False, "clear: an obstacle is still ahead"
            return True, f"clear: nearest {nearest:.3f} > {self.delta:g}, passed"
        return True, f"clear: nearest {nearest:.3f} > {self.delta:g}"

    def obstacle_names(self):
        return [(n, self.key) for n in self.names]


def _sdf(obstacles: Sequence[Any], p: np.ndarray) -> np.ndarray:
    return np.min([ob.signed_distance(p) for ob in obstacles], axis=0)


def free_gap(obstacles: Sequence[Any], centre: np.ndarray, direction: np.ndarray,
             lookahead: float, max_width: float, samples: int = 16, iterations: int = 64,
             tol: float = 1e-4) -> tuple[float, float]:
    """(narrowest free width [units], its distance ahead [units]) along the centre line.

    From points c + s u, s in [0, lookahead] that are outside every obstacle, rays are cast
    both ways along the normal n (sphere tracing: step by the signed distance, which never
    overshoots a surface); the width at a point is the sum of both hit distances, infinite
    unless both sides hit within max_width. Returns (inf, nan) when no point is flanked.
    """
    if not len(obstacles):
        return np.inf, np.nan
    n = across(direction)
    s = np.linspace(0.0, lookahead, max(samples, 2))
    pts = centre + s[:, None] * direction
    free = _sdf(obstacles, pts) > 0.0
    if not free.any():
        return np.inf, np.nan
    pts, s = pts[free], s[free]
    origin = np.vstack([pts, pts])
    dirs = np.vstack([np.tile(n, (len(pts), 1)), np.tile(-n, (len(pts), 1))])
    t = np.zeros(len(origin))
    hit = np.zeros(len(origin), bool)
    live = np.ones(len(origin), bool)
    for _ in range(iterations):
        idx = np.nonzero(live)[0]
        if not len(idx):
            break
        d = _sdf(obstacles, origin[idx] + t[idx, None] * dirs[idx])
        h = d < tol
        hit[idx[h]] = True
        t[idx[~h]] += d[~h]
        live[idx] = ~h & (t[idx] < max_width)
    width = np.where(hit, t, np.inf)
    total = width[: len(pts)] + width[len(pts):]
    k = int(np.argmin(total))
    return float(total[k]), float(s[k])


@dataclass
class GapGuard(Guard):
    lookahead: float
    clearance: float = 0.0
    samples: int = 16
    names: tuple[str, ...] = ()
    key: str = ""

    def evaluate(self, ctx):
        n = across(ctx.direction)
        proj = ctx.offsets @ n
        width = float(proj.max() - proj.min()) if len(proj) else 0.0
        need = width + self.clearance
        obs = self._select(ctx.obstacles, self.names)
        gap, ahead = free_gap(obs, ctx.centre, ctx.direction, self.lookahead, need,
                              self.samples)
        ok = gap < need
        return ok, (f"gap {gap:.3f} < {need:.3f} (width {width:.3f} + clearance "
                    f"{self.clearance:g}) at {ahead:.2f} ahead" if ok else
                    f"gap >= {need:.3f}")

    def obstacle_names(self):
        return [(n, self.key) for n in self.names]


@dataclass
class AllGuard(Guard):
    parts: list[Guard] = field(default_factory=list)
    key: str = ""

    def evaluate(self, ctx):
        out = []
        for g in self.parts:
            ok, why = g.evaluate(ctx)
            if not ok:
                return False, why
            out.append(why)
        return True, "; ".join(out)

    def obstacle_names(self):
        return [x for g in self.parts for x in g.obstacle_names()]


@dataclass
class AnyGuard(Guard):
    parts: list[Guard] = field(default_factory=list)
    key: str = ""

    def evaluate(self, ctx):
        for g in self.parts:
            ok, why = g.evaluate(ctx)
            if ok:
                return True, why
        return False, "none of: " + ", ".join(type(g).__name__ for g in self.parts)

    def obstacle_names(self):
        return [x for g in self.parts for x in g.obstacle_names()]
