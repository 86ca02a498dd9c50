"""The hybrid automaton of the H-infinity formation paper, eq. (1), and its supervisor.

    HMAS = (Q, Sigma, D_q, E, (q0, x(0)))

Q: vertices, each with a formation shape A^q (desired relative positions A_ij = offset_j -
offset_i); Sigma: event labels (form, dismiss, split, unite, transform 1, ... any label);
E: edges (q_from, label, q_to); q0: the initial vertex. The automaton is deterministic: no
vertex has two outgoing edges with the same label (checked at load). Events are fired by
*guards* the supervisor evaluates every control step on the observations; a vertex is kept for
at least a dwell time (the paper's (average) dwell-time assumption): an event that comes too
early is deferred (logged with ``deferred: true``) and taken as soon as the dwell has elapsed.

Scenario section (``automaton:``)::

    automaton:
      initial: scattered            # q0
      dwell: 2.0                    # [s] minimum time in a vertex (per vertex: dwell)
      transition_time: 1.5          # [s] slots blend from the old to the new shape
      delta: 3.0                    # [units] default sensing range of sense / clear guards
      events: [form, split, ...]    # optional: Sigma (edge labels must be in it)
      vertices:
        scattered: {shape: none}    # dismissed: agents hold no shape (active = False)
        base: {}                    # no shape keys: the scenario's own formation
        square: {shape: square, spacing: 1.0, assignment: nearest, align: false}
        pair: {groups: [{agents: [0, 1], shape: line, spacing: 1, center_offset: [0, 2]},
                        {agents: [2, 3], shape: line, spacing: 1, center_offset: [0, -2]}]}
      edges:
        - {from: scattered, label: form, to: square, guard: {time: 1.0}}
        - {from: square, label: split, to: pair, guard: {sense: {obstacle: rock, delta: 2}}}

Shapes use the scenario's formation vocabulary (circle/polygon/line/square/grid/offsets with
radius, spacing, phase_deg, axis, columns, offsets, assignment) through
:func:`mjformation.formation.shapes.offsets`. ``groups`` (a split) partition the agents into
sub-groups, each with its own shape and reference-centre offset ``center_offset`` (d,); pairs in
different groups do not interact (``SupervisorOutput.neighbours``), and an edge to a vertex
without groups unites them. A group may also have its own ``reference`` (any reference kind of
the scenario vocabulary, e.g. ``{kind: waypoints, points: [...], speed: 0.5}``): while the
vertex is active that group's centre follows it instead of the common reference,

    c_g(t) = s_g + path_g(t - t_enter),   slots_g = c_g(t) + R (o_g - center_offset_g)

with tau = t - t_enter [s] the time in the vertex and s_g = the group's slot centre at the
switch (common centre + R center_offset) for kinds whose ``start`` is omitted (straight, wave,
shifting_wave, helix; their path then starts at 0), s_g = 0 for absolute paths (waypoints,
static, or an explicit ``start``). At the next switch (a unite) the slots blend from where the
groups are back onto the common reference over ``transition_time``, so the groups rejoin.
``assignment: nearest`` re-assigns agents to slots at the switch
(minimum sum of squared distances, within each group), so the straight blend paths do not
cross (Turpin et al., CAPT). ``align: true`` turns the shape with the reference heading
(about z in 3-D).

Guards (one key each; combine with ``all: [...]`` / ``any: [...]``):

* ``time: T``: t >= T [s];  ``after: T``: at least T [s] in the current vertex;
* ``region: {box: {low, high}} | {ball: {center, radius}}, of: centre|any|all``: the formation
  centre (mean of the agents) / any agent / all agents inside;
* ``sense: {delta, obstacle}``: some agent within delta of an obstacle (surface distance; a
  name also matches a trench's ``<name>_left``/``<name>_right`` walls; no name: any obstacle);
* ``gap: {lookahead, clearance, samples, obstacle}``: the free gap ahead, measured by casting
  rays both ways along the in-plane normal n of the motion (2-D: the direction turned 90 deg;
  3-D: horizontal) from points on the centre line up to ``lookahead`` [units] ahead (sphere
  tracing on the obstacles' signed distances), is narrower than the current formation's width
  across the motion, max(o . n) - min(o . n), plus ``clearance`` [units];
* ``clear: {delta, obstacle, passed}``: every agent farther than delta from the (named)
  obstacles, and with ``passed: true`` each agent's nearest obstacle point lies behind it
  along the motion (the trench has been passed).

The motion direction is the reference centre velocity (the last non-zero one).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from mjformation.core.config import ASSIGNMENTS, SHAPES, FormationConfig
from mjformation.core.errors import ScenarioError
from mjformation.core.types import RefSample

if TYPE_CHECKING:
    from mjformation.formation.reference import CentrePath

SHAPE_KEYS = tuple(f.name for f in dataclasses.fields(FormationConfig))
VERTEX_KEYS = SHAPE_KEYS + ("groups", "align", "dwell", "transition_time")
GROUP_KEYS = SHAPE_KEYS + ("agents", "center_offset", "reference")
TOP_KEYS = ("initial", "vertices", "edges", "events", "dwell", "transition_time", "delta",
            "align")
EDGE_KEYS = ("from", "label", "to", "guard")
GUARD_KINDS = ("time", "after", "region", "sense", "gap", "clear", "all", "any")

BASE, SHAPE, DISMISSED = "base", "shape", "dismissed"


# ============================================================================ guards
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


def _matches(obstacle_name: str, names: tuple[str, ...]) -> bool:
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
        return [ob for ob in obstacles if _matches(ob.name, names)]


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


# ============================================================================ model
@dataclass(frozen=True)
class Group:
    """One (sub-)group of a vertex: agents (n_g,), their slot offsets (n_g, d) including the
    group's centre offset, the assignment rule and the formation links between its slots;
    path: the group's own centre path while its vertex is active (None: the common one)."""

    agents: tuple[int, ...]
    slots: np.ndarray
    center_offset: np.ndarray
    assignment: str
    links: tuple[tuple[int, int], ...]
    path: GroupPath | None = None


@dataclass(frozen=True)
class GroupPath:
    """A sub-group's own centre path (module docstring): ``path`` the reference kind's
    :class:`CentrePath` in seconds since the switch; ``relative``: it starts at 0 and is
    added to the group's slot centre at the switch (kinds with an omitted ``start``)."""

    path: CentrePath
    relative: bool


@dataclass(frozen=True)
class Vertex:
    """A discrete state q: kind ``base`` (the scenario's formation), ``shape`` or
    ``dismissed``; groups (one for a single shape, several for a split); align; dwell [s]
    before the next switch; transition_time [s] to blend into this vertex."""

    name: str
    kind: str
    groups: tuple[Group, ...]
    align: bool
    dwell: float
    transition_time: float

    @property
    def split(self) -> bool:
        return len(self.groups) > 1


@dataclass(frozen=True)
class Edge:
    """(source, label, target) with the guard that fires it (None: only :meth:`fire`)."""

    source: str
    label: str
    target: str
    guard: Guard | None
    key: str


@dataclass(frozen=True)
class Automaton:
    """Q, Sigma, E and q0 of eq. (1), as parsed from a scenario (see the module docstring)."""

    vertices: Mapping[str, Vertex]
    edges: tuple[Edge, ...]
    labels: tuple[str, ...]
    initial: str
    dwell: float
    transition_time: float
    n_agents: int
    dim: int
    file: str = "<scenario>"

    def outgoing(self, vertex: str) -> tuple[Edge, ...]:
        return tuple(e for e in self.edges if e.source == vertex)


# ============================================================================ parsing
def _err(msg: str, file: str, key: str, value: Any = ScenarioError._MISSING) -> ScenarioError:
    return ScenarioError(msg, file, key, value)


def _num(v: Any, file: str, key: str, low: float | None = 0.0, strict: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise _err("must be a finite number", file, key, v)
    if low is not None and ((v <= low) if strict else (v < low)):
        raise _err(f"must be {'positive' if strict and low == 0 else '>= ' + str(low)}",
                   file, key, v)
    return float(v)


def _vec(v: Any, dim: int, file: str, key: str) -> np.ndarray:
    if not isinstance(v, (list, tuple)) or len(v) != dim or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise _err(f"must be a list of {dim} numbers (agents.dim)", file, key, v)
    return np.asarray(v, float)


def _names(v: Any, file: str, key: str) -> tuple[str, ...]:
    if v is None:
        return ()
    if isinstance(v, str):
        return (v,)
    if isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
        return tuple(v)
    raise _err("must be an obstacle name or a list of names", file, key, v)


def _mapping(v: Any, allowed: Sequence[str], file: str, key: str) -> dict[str, Any]:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise _err("must be a mapping", file, key, v)
    for k in v:
        if k not in allowed:
            raise _err(f"unknown key; allowed: {', '.join(allowed)}", file, f"{key}.{k}", v[k])
    return dict(v)


def parse_guard(raw: Any, dim: int, delta: float, file: str, key: str) -> Guard:
    """A guard from its scenario mapping (one key: the kind)."""
    if not isinstance(raw, Mapping) or len(raw) != 1:
        raise _err(f"a guard is a mapping with exactly one of: {', '.join(GUARD_KINDS)}", file,
                   key, raw)
    kind, body = next(iter(raw.items()))
    k = f"{key}.{kind}"
    if kind == "time":
        return TimeGuard(_num(body, file, k), key=k)
    if kind == "after":
        return AfterGuard(_num(body, file, k), key=k)
    if kind in ("all", "any"):
        if not isinstance(body, list) or not body:
            raise _err("must be a non-empty list of guards", file, k, body)
        parts = [parse_guard(g, dim, delta, file, f"{k}.{m}") for m, g in enumerate(body)]
        return (AllGuard if kind == "all" else AnyGuard)(parts, key=k)
    if kind == "region":
        b = _mapping(body, ("box", "ball", "of"), file, k)
        of = b.get("of", "centre")
        if of not in ("centre", "center", "any", "all"):
            raise _err("must be centre, any or all", file, f"{k}.of", of)
        of = "centre" if of == "center" else of
        if ("box" in b) == ("ball" in b):
            raise _err("give exactly one of box, ball", file, k, body)
        if "box" in b:
            bx = _mapping(b["box"], ("low", "high"), file, f"{k}.box")
            if "low" not in bx or "high" not in bx:
                raise _err("a box needs low and high", file, f"{k}.box", b["box"])
            low = _vec(bx["low"], dim, file, f"{k}.box.low")
            high = _vec(bx["high"], dim, file, f"{k}.box.high")
            if np.any(high < low):
                raise _err("must be >= low componentwise", file, f"{k}.box.high", bx["high"])
            return RegionGuard(low=low, high=high, of=of, key=k)
        bl = _mapping(b["ball"], ("center", "centre", "radius"), file, f"{k}.ball")
        c = bl.get("center", bl.get("centre"))
        if c is None or "radius" not in bl:
            raise _err("a ball needs center and radius", file, f"{k}.ball", b["ball"])
        return RegionGuard(center=_vec(c, dim, file, f"{k}.ball.center"),
                           radius=_num(bl["radius"], file, f"{k}.ball.radius", strict=True),
                           of=of, key=k)
    if kind in ("sense", "clear"):
        allowed = ("delta", "obstacle") + (("passed",) if kind == "clear" else ())
        b = _mapping(body, allowed, file, k)
        d = _num(b.get("delta", delta), file, f"{k}.delta", strict=True)
        names = _names(b.get("obstacle"), file, f"{k}.obstacle")
        if kind == "sense":
            return SenseGuard(d, names, key=k)
        passed = b.get("passed", False)
        if not isinstance(passed, bool):
            raise _err("must be true or false", file, f"{k}.passed", passed)
        return ClearGuard(d, names, passed, key=k)
    if kind == "gap":
        b = _mapping(body, ("lookahead", "clearance", "samples", "obstacle"), file, k)
        if "lookahead" not in b:
            raise _err("a gap guard needs lookahead [units]", file, f"{k}.lookahead")
        samples = b.get("samples", 16)
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
            raise _err("must be an integer >= 2", file, f"{k}.samples", samples)
        return GapGuard(_num(b["lookahead"], file, f"{k}.lookahead", strict=True),
                        _num(b.get("clearance", 0.0), file, f"{k}.clearance"), samples,
                        _names(b.get("obstacle"), file, f"{k}.obstacle"), key=k)
    raise _err(f"unknown guard; choose one of {', '.join(GUARD_KINDS)}", file, k, body)


def _shape_config(raw: Mapping[str, Any], n: int, dim: int, file: str, key: str
                  ) -> FormationConfig:
    from mjformation.scenario.load import build_dataclass

    shape_raw = {k: v for k, v in raw.items() if k in SHAPE_KEYS}
    cfg = build_dataclass(FormationConfig, shape_raw, file, key)
    if cfg.shape not in SHAPES:
        raise _err(f"must be one of {', '.join(SHAPES)} or none", file, f"{key}.shape",
                   cfg.shape)
    if cfg.assignment not in ASSIGNMENTS:
        raise _err(f"must be one of {', '.join(ASSIGNMENTS)}", file, f"{key}.assignment",
                   cfg.assignment)
    if cfg.shape in ("circle", "polygon") and cfg.radius <= 0:
        raise _err("must be positive", file, f"{key}.radius", cfg.radius)
    if cfg.shape in ("line", "square", "grid") and cfg.spacing <= 0:
        raise _err("must be positive", file, f"{key}.spacing", cfg.spacing)
    if cfg.axis:
        if len(cfg.axis) != dim:
            raise _err(f"must have {dim} components", file, f"{key}.axis", list(cfg.axis))
        if not any(cfg.axis):
            raise _err("must not be the zero vector", file, f"{key}.axis", list(cfg.axis))
    if cfg.columns < 0:
        raise _err("must be non-negative", file, f"{key}.columns", cfg.columns)
    if cfg.shape == "offsets":
        if len(cfg.offsets) != n:
            raise _err(f"needs {n} offsets (one per agent of the group)", file,
                       f"{key}.offsets", len(cfg.offsets))
        for m, o in enumerate(cfg.offsets):
            if len(o) != dim:
                raise _err(f"must have {dim} components", file, f"{key}.offsets.{m}", list(o))
    return cfg


def shape_links(slots: np.ndarray, tol: float = 0.05) -> tuple[tuple[int, int], ...]:
    """Formation links between slots (n, d) for drawing: pairs no farther apart than
    (1 + tol) times the largest nearest-neighbour distance (square: the sides; circle: the
    ring; line: consecutive; grid: the 4-neighbours)."""
    n = len(slots)
    if n < 2:
        return ()
    d = np.linalg.norm(slots[:, None] - slots[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    limit = (1.0 + tol) * d.min(1).max()
    i, j = np.nonzero(np.triu(d <= limit, 1))
    return tuple((int(a), int(b)) for a, b in zip(i, j, strict=True))


def _group(raw: Mapping[str, Any], agents: tuple[int, ...], center_offset: np.ndarray, dim: int,
           file: str, key: str, reference: Any = None) -> Group:
    from mjformation.formation.shapes import offsets

    cfg = _shape_config(raw, len(agents), dim, file, key)
    slots = offsets(cfg, len(agents), dim) + center_offset
    path = None if reference is None else _group_path(reference, dim, file, f"{key}.reference")
    return Group(agents, slots, center_offset, cfg.assignment, shape_links(slots), path)


def _group_path(raw: Any, dim: int, file: str, key: str) -> GroupPath:
    """A group's ``reference:`` mapping -> :class:`GroupPath` (validated like the scenario's
    reference; ``time_unit`` is not offered: group paths run in seconds)."""
    from mjformation.formation.reference import defaulted_params, make_centre_path

    if not isinstance(raw, Mapping):
        raise _err("must be a mapping with a kind (a reference spec)", file, key, raw)
    if "kind" not in raw:
        raise _err("needs a kind (straight, wave, waypoints, helix, ...)", file, f"{key}.kind",
                   None)
    kind = raw["kind"]
    params = defaulted_params(kind, {k: v for k, v in raw.items() if k != "kind"}, dim, file,
                              key)
    relative = "start" in params and params["start"] is None
    return GroupPath(make_centre_path(kind, params, dim), relative)


def _vertex(name: str, raw: Any, n: int, dim: int, defaults: Mapping[str, Any], file: str,
            key: str) -> Vertex:
    v = _mapping(raw, VERTEX_KEYS, file, key)
    align = v.get("align", defaults["align"])
    if not isinstance(align, bool):
        raise _err("must be true or false", file, f"{key}.align", align)
    dwell = _num(v.get("dwell", defaults["dwell"]), file, f"{key}.dwell")
    ttime = _num(v.get("transition_time", defaults["transition_time"]), file,
                 f"{key}.transition_time")
    shape_keys = [k for k in v if k in SHAPE_KEYS]
    if "groups" in v:
        if shape_keys:
            raise _err("a split vertex gives its shapes per group, not at the vertex", file,
                       f"{key}.{shape_keys[0]}", v[shape_keys[0]])
        raw_groups = v["groups"]
        if not isinstance(raw_groups, list) or not raw_groups:
            raise _err("must be a non-empty list of groups", file, f"{key}.groups", raw_groups)
        seen: dict[int, int] = {}
        groups = []
        for g, rg in enumerate(raw_groups):
            gk = f"{key}.groups.{g}"
            rg = _mapping(rg, GROUP_KEYS + ("centre_offset",), file, gk)
            agents = rg.get("agents")
            if not isinstance(agents, list) or not agents or not all(
                    isinstance(a, int) and not isinstance(a, bool) for a in agents):
                raise _err("must be a non-empty list of agent indices", file, f"{gk}.agents",
                           agents)
            for a in agents:
                if not 0 <= a < n:
                    raise _err(f"agent index out of range 0..{n - 1}", file, f"{gk}.agents", a)
                if a in seen:
                    raise _err(f"agent {a} is already in group {seen[a]}", file,
                               f"{gk}.agents", agents)
                seen[a] = g
            co = rg.get("center_offset", rg.get("centre_offset"))
            co = np.zeros(dim) if co is None else _vec(co, dim, file, f"{gk}.center_offset")
            groups.append(_group({k: x for k, x in rg.items() if k in SHAPE_KEYS},
                                 tuple(agents), co, dim, file, gk, rg.get("reference")))
        missing = [a for a in range(n) if a not in seen]
        if missing:
            raise _err(f"the groups must partition the agents; missing {missing}", file,
                       f"{key}.groups", raw_groups)
        return Vertex(name, SHAPE, tuple(groups), align, dwell, ttime)
    if v.get("shape") in ("none", None) and "shape" in v:
        others = [k for k in shape_keys if k != "shape"]
        if others:
            raise _err("a vertex with shape none holds no shape", file, f"{key}.{others[0]}",
                       v[others[0]])
        return Vertex(name, DISMISSED, (), align, dwell, ttime)
    if not shape_keys:
        return Vertex(name, BASE, (), align, dwell, ttime)
    if "shape" not in v:
        raise _err("give the vertex's shape (or no shape keys at all for the scenario's "
                   "formation)", file, f"{key}.shape")
    grp = _group({k: v[k] for k in shape_keys}, tuple(range(n)), np.zeros(dim), dim, file, key)
    return Vertex(name, SHAPE, (grp,), align, dwell, ttime)


def parse_automaton(raw: Mapping[str, Any], n_agents: int, dim: int, file: str) -> Automaton:
    """Validate the raw ``automaton`` section into an :class:`Automaton` (ScenarioError with
    the key path on any problem, e.g. two edges with one label from one vertex)."""
    top = _mapping(raw, TOP_KEYS, file, "automaton")
    defaults = {
        "dwell": _num(top.get("dwell", 0.0), file, "automaton.dwell"),
        "transition_time": _num(top.get("transition_time", 1.0), file,
                                "automaton.transition_time"),
        "align": top.get("align", False),
    }
    if not isinstance(defaults["align"], bool):
        raise _err("must be true or false", file, "automaton.align", defaults["align"])
    delta = _num(top.get("delta", 3.0), file, "automaton.delta", strict=True)
    rv = top.get("vertices")
    if not isinstance(rv, Mapping) or not rv:
        raise _err("needs a non-empty mapping of vertices", file, "automaton.vertices", rv)
    vertices = {}
    for name, body in rv.items():
        if not isinstance(name, str) or not name:
            raise _err("vertex names must be non-empty strings", file, "automaton.vertices",
                       name)
        vertices[name] = _vertex(name, body, n_agents, dim, defaults, file,
                                 f"automaton.vertices.{name}")
    initial = top.get("initial")
    if initial not in vertices:
        raise _err(f"must be one of the vertices ({', '.join(vertices)})", file,
                   "automaton.initial", initial)
    labels_raw = top.get("events")
    if labels_raw is not None and (not isinstance(labels_raw, list) or not all(
            isinstance(x, str) and x for x in labels_raw)):
        raise _err("must be a list of event labels", file, "automaton.events", labels_raw)
    re = top.get("edges", [])
    if not isinstance(re, list):
        raise _err("must be a list of edges", file, "automaton.edges", re)
    edges: list[Edge] = []
    seen: dict[tuple[str, str], int] = {}
    for m, e in enumerate(re):
        ek = f"automaton.edges.{m}"
        e = _mapping(e, EDGE_KEYS, file, ek)
        for k in ("from", "label", "to"):
            if k not in e:
                raise _err(f"an edge needs {k}", file, f"{ek}.{k}")
        src, label, dst = e["from"], e["label"], e["to"]
        for k, vname in (("from", src), ("to", dst)):
            if vname not in vertices:
                raise _err(f"unknown vertex; vertices: {', '.join(vertices)}", file,
                           f"{ek}.{k}", vname)
        if not isinstance(label, str) or not label:
            raise _err("must be a non-empty string", file, f"{ek}.label", label)
        if labels_raw is not None and label not in labels_raw:
            raise _err(f"not in automaton.events ({', '.join(labels_raw)})", file,
                       f"{ek}.label", label)
        if (src, label) in seen:
            raise _err(f"the automaton must be deterministic: vertex {src!r} already has an "
                       f"edge labelled {label!r} (automaton.edges.{seen[(src, label)]})", file,
                       f"{ek}.label", label)
        seen[(src, label)] = m
        guard = parse_guard(e["guard"], dim, delta, file, f"{ek}.guard") \
            if e.get("guard") is not None else None
        edges.append(Edge(src, label, dst, guard, ek))
    labels = tuple(labels_raw) if labels_raw is not None else \
        tuple(dict.fromkeys(e.label for e in edges))
    return Automaton(vertices, tuple(edges), labels, initial, defaults["dwell"],
                     defaults["transition_time"], n_agents, dim, file)


# ============================================================================ supervisor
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
        from mjformation.formation.shapes import nearest_assignment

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


def check_obstacle_names(automaton: Automaton, obstacles: Sequence[Any]) -> None:
    """ScenarioError (with the guard's key path) for a guard naming a missing obstacle."""
    have = [ob.name for ob in obstacles]

    def walk(g: Guard | None):
        if g is None:
            return
        for name, key in g.obstacle_names():
            if not any(_matches(h, (name,)) for h in have):
                raise ScenarioError(f"no obstacle named {name!r} (obstacles: "
                                    f"{', '.join(have) or 'none'})", automaton.file,
                                    f"{key}.obstacle", name)

    for e in automaton.edges:
        walk(e.guard)


def build_supervisor(scenario: Any, obstacles: Sequence[Any], dt: float) -> Supervisor:
    """The supervisor of ``scenario.automaton`` (the loop calls this once per run).

    dt [s] is the control period (the supervisor works in seconds and does not need it beyond
    the interface); obstacle names in guards are checked against ``obstacles``.
    """
    auto = parse_automaton(scenario.automaton, scenario.agents.count, scenario.agents.dim,
                           scenario.source)
    check_obstacle_names(auto, obstacles)
    return Supervisor(auto)
