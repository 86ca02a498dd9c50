"""Load and validate scenario files into :class:`~mjformation.core.config.Scenario`.

Everything a run needs is checked here, before any work starts: unknown keys, wrong types,
NaN, non-positive sizes, a control period that is not a multiple of the timestep, agents that
start overlapping each other or inside an obstacle, controller parameters. Each problem is a
:class:`~mjformation.core.errors.ScenarioError` naming the file, the key path and the value.

``overrides`` are ``key.path=value`` strings (the CLI's ``--set``); the value is parsed as YAML,
so ``--set sim.steps=50`` gives an int and ``--set obstacles=[]`` a list.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from mjformation.core import config as S
from mjformation.core.errors import ScenarioError
from mjformation.core.paths import SCENES_DIR

TOP_LEVEL = ("name", "description", "sim", "agents", "formation", "reference", "obstacles",
             "controller", "render", "automaton")



# ----------------------------------------------------------------------------- raw dict level
def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        builtin = SCENES_DIR / f"{path}.yaml" if path.suffix == "" else SCENES_DIR / path.name
        if builtin.is_file():
            path = builtin
        else:
            raise ScenarioError("no such scenario file (or built-in scenario name)", str(path))
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ScenarioError(f"invalid YAML{where}: {getattr(exc, 'problem', exc)}", str(path))
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError("a scenario file must be a mapping of sections", str(path))
    raw.setdefault("name", path.stem)
    raw["__source__"] = str(path)
    return raw


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str], file: str) -> dict[str, Any]:
    """A copy of ``raw`` with each ``a.b.c=value`` set (lists indexed by number: obstacles.0.r)."""
    raw = copy.deepcopy(raw)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError("an override must look like key.path=value", "<cli>", "--set",
                                item)
        key, text = item.split("=", 1)
        key = key.strip()
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ScenarioError("the override value is not valid YAML", "<cli>", key, text)
        parts = key.split(".")
        node: Any = raw
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ScenarioError(f"no such list index (the list has {len(node)} "
                                        "entries)", file, key, item.split("=", 1)[1])
                if last:
                    node[int(part)] = value
                else:
                    node = node[int(part)]
            else:
                if last:
                    node[part] = value
                else:
                    if node.get(part) is None:
                        node[part] = {}
                    if isinstance(node[part], str) and part == "controller":
                        node[part] = {"name": node[part]}
                    node = node[part]
                    if not isinstance(node, (dict, list)):
                        raise ScenarioError("cannot set a key inside a non-mapping", "<cli>",
                                            key, node)
    return raw


# ----------------------------------------------------------------------------- typed fields
def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# YAML 1.1 reads 1e-6 (no dot) as a string; accept scientific notation as the number it means.
_SCIENTIFIC = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")


def _check_float(v: Any, file: str, key: str) -> float:
    if isinstance(v, str) and _SCIENTIFIC.fullmatch(v.strip()):
        v = float(v)
    if not _is_number(v):
        raise ScenarioError("must be a number", file, key, v)
    if not math.isfinite(v):
        raise ScenarioError("must be finite (not NaN or inf)", file, key, v)
    return float(v)


def _convert(tp: Any, v: Any, file: str, key: str) -> Any:
    """Convert a YAML value to the annotated field type, or raise ScenarioError."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is float:
        return _check_float(v, file, key)
    if tp is int:
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool):
            raise ScenarioError("must be an integer", file, key, v)
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise ScenarioError("must be true or false", file, key, v)
        return v
    if tp is str:
        if not isinstance(v, str):
            raise ScenarioError("must be a string", file, key, v)
        return v
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], v, file, key)
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise ScenarioError("must be a list", file, key, v)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], x, file, f"{key}.{i}") for i, x in enumerate(v))
        return tuple(_convert(a, x, file, f"{key}.{i}") for i, (a, x) in enumerate(zip(args, v)))
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, v, file, key)
    if tp is typing.Any or origin in (Mapping, dict) or tp in (dict, Mapping):
        if origin in (Mapping, dict) and not isinstance(v, dict):
            raise ScenarioError("must be a mapping", file, key, v)
        return v
    return v


def build_dataclass(cls: type, raw: Any, file: str, key: str) -> Any:
    """``cls(**raw)`` with unknown keys and wrong types reported as ScenarioError."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError("must be a mapping", file, key, raw)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in raw.items():
        if k not in fields:
            raise ScenarioError(f"unknown key; allowed: {', '.join(sorted(fields))}", file,
                                f"{key}.{k}" if key else k, v)
        kwargs[k] = _convert(hints[k], v, file, f"{key}.{k}" if key else k)
    missing = [n for n, f in fields.items() if n not in kwargs
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ScenarioError(f"missing required key {missing[0]!r}", file,
                            f"{key}.{missing[0]}" if key else missing[0])
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(str(exc), file, key)


# ----------------------------------------------------------------------------- section checks
def _positive(value: float, file: str, key: str, allow_zero: bool = False) -> None:
    if (value < 0) if allow_zero else (value <= 0):
        raise ScenarioError("must be " + ("non-negative" if allow_zero else "positive"), file,
                            key, value)


def _choice(value: str, choices: Iterable[str], file: str, key: str) -> None:
    if value not in choices:
        raise ScenarioError(f"must be one of {', '.join(choices)}", file, key, value)


def _vector(value: tuple, dim: int, file: str, key: str, allow_empty: bool = True) -> None:
    if allow_empty and len(value) == 0:
        return
    if len(value) != dim:
        raise ScenarioError(f"must have {dim} components (agents.dim)", file, key, list(value))


def _sim(raw: Any, file: str) -> S.SimConfig:
    raw = dict(raw or {})
    duration = raw.pop("duration", None)
    sim = build_dataclass(S.SimConfig, raw, file, "sim")
    _positive(sim.timestep, file, "sim.timestep")
    _positive(sim.control_period, file, "sim.control_period")
    ratio = sim.control_period / sim.timestep
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise ScenarioError(f"must be a whole multiple of sim.timestep = {sim.timestep}", file,
                            "sim.control_period", sim.control_period)
    if duration is not None:
        d = _check_float(duration, file, "sim.duration")
        _positive(d, file, "sim.duration")
        steps = d / sim.control_period
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
            raise ScenarioError("must be a whole number of control periods", file,
                                "sim.duration", duration)
        sim = dataclasses.replace(sim, steps=int(round(steps)))
    _positive(sim.steps, file, "sim.steps")
    _choice(sim.plant, S.PLANTS, file, "sim.plant")
    _choice(sim.integrator, ("RK4", "Euler", "implicit", "implicitfast"), file, "sim.integrator")
    _positive(sim.velocity_noise, file, "sim.velocity_noise", allow_zero=True)
    if sim.seed < 0:
        raise ScenarioError("must be non-negative", file, "sim.seed", sim.seed)
    return sim


def _agents(raw: Any, file: str) -> S.AgentsConfig:
    ag = build_dataclass(S.AgentsConfig, raw, file, "agents")
    _positive(ag.count, file, "agents.count")
    if ag.dim not in (2, 3):
        raise ScenarioError("must be 2 or 3", file, "agents.dim", ag.dim)
    for k in ("radius", "mass", "max_input", "max_velocity", "velocity_gain"):
        _positive(getattr(ag, k), file, f"agents.{k}")
    _positive(ag.damping, file, "agents.damping", allow_zero=True)
    _choice(ag.dynamics, S.DYNAMICS, file, "agents.dynamics")
    ini = ag.initial
    _choice(ini.kind, S.INITIAL_KINDS, file, "agents.initial.kind")
    _vector(ini.center, ag.dim, file, "agents.initial.center")
    if ini.kind == "explicit":
        if len(ini.positions) != ag.count:
            raise ScenarioError(f"needs {ag.count} positions (agents.count)", file,
                                "agents.initial.positions", len(ini.positions))
    for i, p in enumerate(ini.positions):
        _vector(p, ag.dim, file, f"agents.initial.positions.{i}", allow_empty=False)
    if ini.velocities and len(ini.velocities) != ag.count:
        raise ScenarioError(f"needs {ag.count} velocities or none", file,
                            "agents.initial.velocities", len(ini.velocities))
    for i, v in enumerate(ini.velocities):
        _vector(v, ag.dim, file, f"agents.initial.velocities.{i}", allow_empty=False)
    if ini.kind == "circle":
        _positive(ini.radius, file, "agents.initial.radius")
    if ini.kind == "random" and ini.high <= ini.low:
        raise ScenarioError("must be greater than agents.initial.low", file,
                            "agents.initial.high", ini.high)
    return ag


def _formation(raw: Any, file: str, n: int, dim: int) -> S.FormationConfig:
    fo = build_dataclass(S.FormationConfig, raw, file, "formation")
    _choice(fo.shape, S.SHAPES, file, "formation.shape")
    _choice(fo.assignment, S.ASSIGNMENTS, file, "formation.assignment")
    if fo.shape in ("circle", "polygon"):
        _positive(fo.radius, file, "formation.radius")
    if fo.shape in ("line", "square", "grid"):
        _positive(fo.spacing, file, "formation.spacing")
    _vector(fo.axis, dim, file, "formation.axis")
    if fo.axis and not any(fo.axis):
        raise ScenarioError("must not be the zero vector", file, "formation.axis", fo.axis)
    if fo.shape == "offsets":
        if len(fo.offsets) != n:
            raise ScenarioError(f"needs {n} offsets (agents.count)", file, "formation.offsets",
                                len(fo.offsets))
        for i, o in enumerate(fo.offsets):
            _vector(o, dim, file, f"formation.offsets.{i}", allow_empty=False)
    if fo.columns < 0:
        raise ScenarioError("must be non-negative", file, "formation.columns", fo.columns)
    return fo


def _reference(raw: Any, file: str, dim: int) -> S.ReferenceConfig:
    from mjformation.formation.reference import defaulted_params

    raw = dict(raw or {})
    kind = raw.pop("kind", "straight")
    time_unit = raw.pop("time_unit", 1.0)
    time_unit = _check_float(time_unit, file, "reference.time_unit")
    _positive(time_unit, file, "reference.time_unit")
    if not isinstance(kind, str):
        raise ScenarioError("must be a string", file, "reference.kind", kind)
    defaulted_params(kind, raw, dim, file)  # every parameter checked here, before any work
    return S.ReferenceConfig(kind=kind, time_unit=time_unit, params=types.MappingProxyType(raw))


_OBSTACLE_NEEDS = {
    "sphere": ("radius",), "cylinder": ("radius", "height"), "capsule": ("radius", "half_length"),
    "box": ("half_sizes",), "trench": ("gap", "wall_length", "wall_thickness", "direction"),
    "mesh": ("file",), "point": (),
}


def _obstacles(raw: Any, file: str, dim: int) -> tuple[S.ObstacleConfig, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ScenarioError("must be a list of obstacles", file, "obstacles", raw)
    out, names = [], set()
    for i, item in enumerate(raw):
        key = f"obstacles.{i}"
        if not isinstance(item, dict):
            raise ScenarioError("must be a mapping", file, key, item)
        item = dict(item)
        kind = item.get("kind")
        if kind not in S.OBSTACLE_KINDS:
            raise ScenarioError(f"must be one of {', '.join(S.OBSTACLE_KINDS)}", file,
                                f"{key}.kind", kind)
        item.setdefault("name", f"{kind}{i}")
        if "center" not in item:
            raise ScenarioError("missing required key 'center'", file, f"{key}.center")
        ob = build_dataclass(S.ObstacleConfig, item, file, key)
        if ob.name in names:
            raise ScenarioError("duplicate obstacle name", file, f"{key}.name", ob.name)
        names.add(ob.name)
        _vector(ob.center, dim, file, f"{key}.center", allow_empty=False)
        _vector(ob.velocity, dim, file, f"{key}.velocity")
        for need in _OBSTACLE_NEEDS[kind]:
            if need not in item:
                raise ScenarioError(f"a {kind} needs {need!r}", file, f"{key}.{need}")
        for k in ("radius", "height", "half_length", "gap", "wall_length", "wall_thickness",
                  "scale"):
            if k in item or k in ("height", "scale"):
                _positive(getattr(ob, k), file, f"{key}.{k}", allow_zero=(kind == "point"
                                                                           and k == "radius"))
        _positive(ob.margin, file, f"{key}.margin", allow_zero=True)
        if kind == "box":
            _vector(ob.half_sizes, dim, file, f"{key}.half_sizes", allow_empty=False)
            for j, h in enumerate(ob.half_sizes):
                _positive(h, file, f"{key}.half_sizes.{j}")
        if len(ob.euler_deg) != 3:
            raise ScenarioError("must have 3 angles (x, y, z) [deg]", file, f"{key}.euler_deg",
                                ob.euler_deg)
        if kind == "trench":
            _vector(ob.direction, dim, file, f"{key}.direction", allow_empty=False)
            if not any(ob.direction):
                raise ScenarioError("must not be the zero vector", file, f"{key}.direction",
                                    ob.direction)
        if kind == "mesh":
            from mjformation.core.paths import asset_path

            try:
                asset_path(ob.file)
            except FileNotFoundError:
                raise ScenarioError("mesh file not found (looked in assets/)", file,
                                    f"{key}.file", ob.file) from None
        out.append(ob)
    return tuple(out)


def _render(raw: Any, file: str) -> S.RenderConfig:
    if isinstance(raw, bool):
        raw = {"enabled": raw}
    r = build_dataclass(S.RenderConfig, raw, file, "render")
    _choice(r.camera, S.CAMERAS, file, "render.camera")
    _choice(r.quality, S.QUALITIES, file, "render.quality")
    for k in ("width", "height", "fps", "speed"):
        _positive(getattr(r, k), file, f"render.{k}")
    _positive(r.trail, file, "render.trail", allow_zero=True)
    for k in ("width", "height"):
        if getattr(r, k) % 2:
            raise ScenarioError("must be even (H.264 video needs even frame sizes)", file,
                                f"render.{k}", getattr(r, k))
    if r.width > 4096 or r.height > 4096:
        raise ScenarioError("video size must be at most 4096 px", file, "render.width",
                            (r.width, r.height))
    return r


def _controller(raw: Any, file: str) -> tuple[str, dict[str, Any]]:
    """``controller: NAME`` or ``controller: {name: NAME, ...params}`` -> (name, inline params)."""
    from mjformation.controllers import CONTROLLERS

    if raw is None:
        raw = "lqr"
    if isinstance(raw, str):
        name, inline = raw, {}
    elif isinstance(raw, dict):
        inline = dict(raw)
        name = inline.pop("name", None)
        if not isinstance(name, str):
            raise ScenarioError("needs a name", file, "controller.name", name)
    else:
        raise ScenarioError("must be a controller name or a mapping with a name", file,
                            "controller", raw)
    if name not in CONTROLLERS:
        raise ScenarioError(f"unknown controller; available: {', '.join(CONTROLLERS)}", file,
                            "controller", name)
    return name, inline


def validate_controller_params(name: str, params: Mapping[str, Any], file: str,
                               key: str | None = None) -> Any:
    """Build controller ``name``'s Params from ``params`` (ScenarioError on bad input)."""
    from mjformation.controllers import controller_class

    cls = controller_class(name)
    p = build_dataclass(cls.Params, dict(params), file, key or name)
    try:
        cls(p)
    except (ValueError, TypeError) as exc:
        field = getattr(exc, "field", None)
        k = f"{key or name}.{field}" if field else (key or name)
        raise ScenarioError(str(exc), file, k, getattr(p, field) if field else
                            ScenarioError._MISSING)
    return p


# ----------------------------------------------------------------------------- entry points
def load_scenario_dict(raw: Mapping[str, Any], source: str = "<dict>",
                       overrides: Iterable[str] = ()) -> S.Scenario:
    """Validate a raw scenario mapping (as read from YAML) into a Scenario."""
    from mjformation.controllers import CONTROLLERS

    raw = dict(raw)
    source = raw.pop("__source__", source)
    raw = apply_overrides(raw, overrides, source)
    file = source
    for k in raw:
        if k not in TOP_LEVEL and k not in CONTROLLERS:
            raise ScenarioError(f"unknown section; allowed: {', '.join(TOP_LEVEL)} or a "
                                f"controller name ({', '.join(CONTROLLERS)})", file, k, raw[k])
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ScenarioError("must be a string", file, "name", name)
    sim = _sim(raw.get("sim"), file)
    agents = _agents(raw.get("agents"), file)
    n, dim = agents.count, agents.dim
    formation = _formation(raw.get("formation"), file, n, dim)
    reference = _reference(raw.get("reference"), file, dim)
    obstacles = _obstacles(raw.get("obstacles"), file, dim)
    render = _render(raw.get("render"), file)
    controller, inline = _controller(raw.get("controller"), file)
    params: dict[str, dict[str, Any]] = {}
    for cname in CONTROLLERS:
        if cname in raw:
            if not isinstance(raw[cname], dict):
                raise ScenarioError("controller parameters must be a mapping", file, cname,
                                    raw[cname])
            params[cname] = dict(raw[cname])
    if inline:
        params[controller] = {**params.get(controller, {}), **inline}
    for cname, p in params.items():
        validate_controller_params(cname, p, file)
    automaton = raw.get("automaton")
    if automaton is not None:
        if not isinstance(automaton, dict):
            raise ScenarioError("must be a mapping", file, "automaton", automaton)
        from mjformation.formation.automaton import parse_automaton

        parse_automaton(automaton, n, dim, file)
    description = raw.get("description", "")
    scenario = S.Scenario(name=name, source=source, sim=sim, agents=agents, formation=formation,
                          reference=reference, obstacles=obstacles, controller=controller,
                          controller_params=types.MappingProxyType(params), render=render,
                          automaton=automaton, description=str(description or ""))
    from mjformation.scenario.initial import check_initial_state

    check_initial_state(scenario)
    return scenario


def load_scenario(path: str | Path, overrides: Iterable[str] = ()) -> S.Scenario:
    """Read and validate a scenario file (or a built-in scenario name from scenes/)."""
    raw = read_yaml(path)
    return load_scenario_dict(raw, raw["__source__"], overrides)


def builtin_scenarios() -> list[Path]:
    """The scenario files shipped in scenes/."""
    return sorted(SCENES_DIR.glob("*.yaml"))
