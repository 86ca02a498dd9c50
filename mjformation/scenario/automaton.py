"""The scenario's ``automaton:`` section read into a hybrid
:class:`~mjformation.formation.automaton.Automaton` (syntax: ``docs/scenario.md``, section
``automaton``), and the supervisor of a scenario.

Every problem is a :class:`~mjformation.core.errors.ScenarioError` naming the file, the dotted
key path (``automaton.edges.1.label``, ``automaton.vertices.wide.radius``) and the value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mjformation.core.config import FormationConfig, Scenario
from mjformation.core.errors import ScenarioError
from mjformation.core.validation import as_bool, as_mapping, as_number, as_vector
from mjformation.formation.automaton import (
    BASE,
    DISMISSED,
    SHAPE,
    Automaton,
    Edge,
    Group,
    GroupPath,
    Vertex,
    shape_links,
)
from mjformation.formation.guards import (
    GUARD_KINDS,
    AfterGuard,
    AllGuard,
    AnyGuard,
    ClearGuard,
    GapGuard,
    Guard,
    RegionGuard,
    SenseGuard,
    TimeGuard,
    matches_name,
)
from mjformation.formation.reference import defaulted_params, make_centre_path
from mjformation.formation.shapes import offsets
from mjformation.formation.supervisor import Supervisor
from mjformation.scenario.formation import formation_config

SHAPE_KEYS = tuple(f.name for f in dataclasses.fields(FormationConfig))
VERTEX_KEYS = SHAPE_KEYS + ("groups", "align", "dwell", "transition_time")
GROUP_KEYS = SHAPE_KEYS + ("agents", "center_offset", "centre_offset", "reference")
TOP_KEYS = ("initial", "vertices", "edges", "events", "dwell", "transition_time", "delta",
            "align")
EDGE_KEYS = ("from", "label", "to", "guard")


def _names(v: Any, file: str, key: str) -> tuple[str, ...]:
    if v is None:
        return ()
    if isinstance(v, str):
        return (v,)
    if isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
        return tuple(v)
    raise ScenarioError("must be an obstacle name or a list of names", file, key, v)


def _point(v: Any, dim: int, file: str, key: str) -> np.ndarray:
    return np.asarray(as_vector(v, dim, file, key), float)


def _region(body: Any, dim: int, file: str, k: str) -> RegionGuard:
    b = as_mapping(body, ("box", "ball", "of"), file, k)
    of = b.get("of", "centre")
    if of not in ("centre", "center", "any", "all"):
        raise ScenarioError("must be centre, any or all", file, f"{k}.of", of)
    of = "centre" if of == "center" else of
    if ("box" in b) == ("ball" in b):
        raise ScenarioError("give exactly one of box, ball", file, k, body)
    if "box" in b:
        bx = as_mapping(b["box"], ("low", "high"), file, f"{k}.box")
        if "low" not in bx or "high" not in bx:
            raise ScenarioError("a box needs low and high", file, f"{k}.box", b["box"])
        low = _point(bx["low"], dim, file, f"{k}.box.low")
        high = _point(bx["high"], dim, file, f"{k}.box.high")
        if np.any(high < low):
            raise ScenarioError("must be >= low componentwise", file, f"{k}.box.high",
                                bx["high"])
        return RegionGuard(low=low, high=high, of=of, key=k)
    bl = as_mapping(b["ball"], ("center", "centre", "radius"), file, f"{k}.ball")
    c = bl.get("center", bl.get("centre"))
    if c is None or "radius" not in bl:
        raise ScenarioError("a ball needs center and radius", file, f"{k}.ball", b["ball"])
    return RegionGuard(center=_point(c, dim, file, f"{k}.ball.center"),
                       radius=as_number(bl["radius"], file, f"{k}.ball.radius", low=0,
                                        strict=True),
                       of=of, key=k)


def parse_guard(raw: Any, dim: int, delta: float, file: str, key: str) -> Guard:
    """A guard from its scenario mapping (one key: the kind); delta [units]: the default
    sensing range of sense / clear guards."""
    if not isinstance(raw, Mapping) or len(raw) != 1:
        raise ScenarioError(f"a guard is a mapping with exactly one of: {', '.join(GUARD_KINDS)}",
                            file, key, raw)
    kind, body = next(iter(raw.items()))
    k = f"{key}.{kind}"
    if kind == "time":
        return TimeGuard(as_number(body, file, k, low=0), key=k)
    if kind == "after":
        return AfterGuard(as_number(body, file, k, low=0), key=k)
    if kind in ("all", "any"):
        if not isinstance(body, list) or not body:
            raise ScenarioError("must be a non-empty list of guards", file, k, body)
        parts = [parse_guard(g, dim, delta, file, f"{k}.{m}") for m, g in enumerate(body)]
        return (AllGuard if kind == "all" else AnyGuard)(parts, key=k)
    if kind == "region":
        return _region(body, dim, file, k)
    if kind in ("sense", "clear"):
        allowed = ("delta", "obstacle") + (("passed",) if kind == "clear" else ())
        b = as_mapping(body, allowed, file, k)
        d = as_number(b.get("delta", delta), file, f"{k}.delta", low=0, strict=True)
        names = _names(b.get("obstacle"), file, f"{k}.obstacle")
        if kind == "sense":
            return SenseGuard(d, names, key=k)
        return ClearGuard(d, names, as_bool(b.get("passed", False), file, f"{k}.passed"), key=k)
    if kind == "gap":
        b = as_mapping(body, ("lookahead", "clearance", "samples", "obstacle"), file, k)
        if "lookahead" not in b:
            raise ScenarioError("a gap guard needs lookahead [units]", file, f"{k}.lookahead")
        samples = b.get("samples", 16)
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
            raise ScenarioError("must be an integer >= 2", file, f"{k}.samples", samples)
        return GapGuard(as_number(b["lookahead"], file, f"{k}.lookahead", low=0, strict=True),
                        as_number(b.get("clearance", 0.0), file, f"{k}.clearance", low=0),
                        samples, _names(b.get("obstacle"), file, f"{k}.obstacle"), key=k)
    raise ScenarioError(f"unknown guard; choose one of {', '.join(GUARD_KINDS)}", file, k, body)


def _group_path(raw: Any, dim: int, file: str, key: str) -> GroupPath:
    """A group's ``reference:`` mapping (checked like the scenario's reference; no
    ``time_unit``: group paths run in seconds since the switch)."""
    if not isinstance(raw, Mapping):
        raise ScenarioError("must be a mapping with a kind (a reference spec)", file, key, raw)
    if "kind" not in raw:
        raise ScenarioError("needs a kind (straight, wave, waypoints, helix, ...)", file,
                            f"{key}.kind", None)
    kind = raw["kind"]
    params = defaulted_params(kind, {k: v for k, v in raw.items() if k != "kind"}, dim, file,
                              key)
    relative = "start" in params and params["start"] is None
    return GroupPath(make_centre_path(kind, params, dim), relative)


def _group(raw: Mapping[str, Any], agents: tuple[int, ...], center_offset: np.ndarray, dim: int,
           file: str, key: str, reference: Any = None) -> Group:
    shape_raw = {k: v for k, v in raw.items() if k in SHAPE_KEYS}
    cfg = formation_config(shape_raw, len(agents), dim, file, key,
                           count="one per agent of the group")
    slots = offsets(cfg, len(agents), dim) + center_offset
    path = None if reference is None else _group_path(reference, dim, file, f"{key}.reference")
    return Group(agents, slots, center_offset, cfg.assignment, shape_links(slots), path)


def _groups(raw_groups: Any, n: int, dim: int, file: str, key: str) -> tuple[Group, ...]:
    """The groups of a split vertex: they partition the agents 0..n-1."""
    if not isinstance(raw_groups, list) or not raw_groups:
        raise ScenarioError("must be a non-empty list of groups", file, key, raw_groups)
    seen: dict[int, int] = {}
    groups = []
    for g, rg in enumerate(raw_groups):
        gk = f"{key}.{g}"
        rg = as_mapping(rg, GROUP_KEYS, file, gk)
        agents = rg.get("agents")
        if not isinstance(agents, list) or not agents or not all(
                isinstance(a, int) and not isinstance(a, bool) for a in agents):
            raise ScenarioError("must be a non-empty list of agent indices", file,
                                f"{gk}.agents", agents)
        for a in agents:
            if not 0 <= a < n:
                raise ScenarioError(f"agent index out of range 0..{n - 1}", file,
                                    f"{gk}.agents", a)
            if a in seen:
                raise ScenarioError(f"agent {a} is already in group {seen[a]}", file,
                                    f"{gk}.agents", agents)
            seen[a] = g
        co = rg.get("center_offset", rg.get("centre_offset"))
        co = np.zeros(dim) if co is None else _point(co, dim, file, f"{gk}.center_offset")
        groups.append(_group(rg, tuple(agents), co, dim, file, gk, rg.get("reference")))
    missing = [a for a in range(n) if a not in seen]
    if missing:
        raise ScenarioError(f"the groups must partition the agents; missing {missing}", file,
                            key, raw_groups)
    return tuple(groups)


def _vertex(name: str, raw: Any, n: int, dim: int, defaults: Mapping[str, Any], file: str,
            key: str) -> Vertex:
    v = as_mapping(raw, VERTEX_KEYS, file, key)
    align = as_bool(v.get("align", defaults["align"]), file, f"{key}.align")
    dwell = as_number(v.get("dwell", defaults["dwell"]), file, f"{key}.dwell", low=0)
    ttime = as_number(v.get("transition_time", defaults["transition_time"]), file,
                      f"{key}.transition_time", low=0)
    shape_keys = [k for k in v if k in SHAPE_KEYS]
    if "groups" in v:
        if shape_keys:
            raise ScenarioError("a split vertex gives its shapes per group, not at the vertex",
                                file, f"{key}.{shape_keys[0]}", v[shape_keys[0]])
        groups = _groups(v["groups"], n, dim, file, f"{key}.groups")
        return Vertex(name, SHAPE, groups, align, dwell, ttime)
    if v.get("shape") in ("none", None) and "shape" in v:
        others = [k for k in shape_keys if k != "shape"]
        if others:
            raise ScenarioError("a vertex with shape none holds no shape", file,
                                f"{key}.{others[0]}", v[others[0]])
        return Vertex(name, DISMISSED, (), align, dwell, ttime)
    if not shape_keys:
        return Vertex(name, BASE, (), align, dwell, ttime)
    if "shape" not in v:
        raise ScenarioError("give the vertex's shape (or no shape keys at all for the "
                            "scenario's formation)", file, f"{key}.shape")
    grp = _group(v, tuple(range(n)), np.zeros(dim), dim, file, key)
    return Vertex(name, SHAPE, (grp,), align, dwell, ttime)


def _edges(raw: Any, vertices: Mapping[str, Vertex], labels: list[str] | None, dim: int,
           delta: float, file: str) -> list[Edge]:
    """The edges, deterministic (one label at most once per source vertex)."""
    if not isinstance(raw, list):
        raise ScenarioError("must be a list of edges", file, "automaton.edges", raw)
    edges: list[Edge] = []
    seen: dict[tuple[str, str], int] = {}
    for m, e in enumerate(raw):
        ek = f"automaton.edges.{m}"
        e = as_mapping(e, EDGE_KEYS, file, ek)
        for k in ("from", "label", "to"):
            if k not in e:
                raise ScenarioError(f"an edge needs {k}", file, f"{ek}.{k}")
        src, label, dst = e["from"], e["label"], e["to"]
        for k, vname in (("from", src), ("to", dst)):
            if vname not in vertices:
                raise ScenarioError(f"unknown vertex; vertices: {', '.join(vertices)}", file,
                                    f"{ek}.{k}", vname)
        if not isinstance(label, str) or not label:
            raise ScenarioError("must be a non-empty string", file, f"{ek}.label", label)
        if labels is not None and label not in labels:
            raise ScenarioError(f"not in automaton.events ({', '.join(labels)})", file,
                                f"{ek}.label", label)
        if (src, label) in seen:
            raise ScenarioError(f"the automaton must be deterministic: vertex {src!r} already "
                                f"has an edge labelled {label!r} "
                                f"(automaton.edges.{seen[(src, label)]})", file, f"{ek}.label",
                                label)
        seen[(src, label)] = m
        guard = parse_guard(e["guard"], dim, delta, file, f"{ek}.guard") \
            if e.get("guard") is not None else None
        edges.append(Edge(src, label, dst, guard, ek))
    return edges


def parse_automaton(raw: Mapping[str, Any], n_agents: int, dim: int, file: str) -> Automaton:
    """The raw ``automaton`` section for N = n_agents agents in d = dim as an
    :class:`Automaton` (ScenarioError with the key path on any problem)."""
    top = as_mapping(raw, TOP_KEYS, file, "automaton")
    defaults = {
        "dwell": as_number(top.get("dwell", 0.0), file, "automaton.dwell", low=0),
        "transition_time": as_number(top.get("transition_time", 1.0), file,
                                     "automaton.transition_time", low=0),
        "align": as_bool(top.get("align", False), file, "automaton.align"),
    }
    delta = as_number(top.get("delta", 3.0), file, "automaton.delta", low=0, strict=True)
    rv = top.get("vertices")
    if not isinstance(rv, Mapping) or not rv:
        raise ScenarioError("needs a non-empty mapping of vertices", file,
                            "automaton.vertices", rv)
    vertices = {}
    for name, body in rv.items():
        if not isinstance(name, str) or not name:
            raise ScenarioError("vertex names must be non-empty strings", file,
                                "automaton.vertices", name)
        vertices[name] = _vertex(name, body, n_agents, dim, defaults, file,
                                 f"automaton.vertices.{name}")
    initial = top.get("initial")
    if initial not in vertices:
        raise ScenarioError(f"must be one of the vertices ({', '.join(vertices)})", file,
                            "automaton.initial", initial)
    labels = top.get("events")
    if labels is not None and (not isinstance(labels, list) or not all(
            isinstance(x, str) and x for x in labels)):
        raise ScenarioError("must be a list of event labels", file, "automaton.events", labels)
    edges = _edges(top.get("edges", []), vertices, labels, dim, delta, file)
    sigma = tuple(labels) if labels is not None else tuple(dict.fromkeys(e.label for e in edges))
    return Automaton(vertices, tuple(edges), sigma, initial, defaults["dwell"],
                     defaults["transition_time"], n_agents, dim, file)


def check_obstacle_names(automaton: Automaton, obstacles: Sequence[Any]) -> None:
    """ScenarioError (at the guard's key path) for a guard naming no obstacle of the scene."""
    have = [ob.name for ob in obstacles]

    def walk(g: Guard | None):
        if g is None:
            return
        for name, key in g.obstacle_names():
            if not any(matches_name(h, (name,)) for h in have):
                raise ScenarioError(f"no obstacle named {name!r} (obstacles: "
                                    f"{', '.join(have) or 'none'})", automaton.file,
                                    f"{key}.obstacle", name)

    for e in automaton.edges:
        walk(e.guard)


def build_supervisor(scenario: Scenario, obstacles: Sequence[Any], dt: float) -> Supervisor:
    """The supervisor of ``scenario.automaton`` (the loop calls this once per run).

    dt [s] is the control period (the supervisor works in seconds; it is part of the
    interface only); obstacle names in guards are checked against ``obstacles``.
    """
    auto = parse_automaton(scenario.automaton, scenario.agents.count, scenario.agents.dim,
                           scenario.source)
    check_obstacle_names(auto, obstacles)
    return Supervisor(auto)
