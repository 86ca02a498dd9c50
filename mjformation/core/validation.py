"""The checks of every input: controller parameters and scenario sections.

Controller parameters: :func:`check_positive` / :func:`check_integer` raise a
:class:`ParamError` naming the field and the value; the scenario loader adds the file and the
key path, so a bad parameter reads ``file: mpc.horizon = 0: must be ...``.

Scenario input: :func:`as_number`, :func:`as_integer`, :func:`as_bool`, :func:`as_str`,
:func:`one_of`, :func:`positive`, :func:`at_most`, :func:`as_vector`, :func:`as_mapping`,
:func:`safe_name` and the typed-field conversion :func:`build_dataclass` raise a
:class:`~mjformation.core.errors.ScenarioError` naming the file, the dotted key path and the
value, in one line.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mjformation.core.errors import ScenarioError


def param(default: Any = dataclasses.MISSING, *, unit: str = "", doc: str,
          default_factory: Any = dataclasses.MISSING) -> Any:
    """A documented dataclass field for a controller's ``Params`` (or any config dataclass).

    ``unit``: the SI-like unit in brackets' words (``"s"``, ``"units/s^2"``, ``""`` for a
    pure number); ``doc``: one sentence on what it means. ``mjformation describe`` and
    ``docs/scenario.md``'s controller tables are generated from this metadata.
    """
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={"unit": unit, "doc": doc})


def field_doc(f: dataclasses.Field) -> tuple[str, str]:
    """(unit, doc) of a field made with :func:`param` (("", "") for a plain field)."""
    return f.metadata.get("unit", ""), f.metadata.get("doc", "")


class ParamError(ValueError):
    """A bad controller parameter: ``field`` names it, the loader adds the file and key path."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(message)


def check_positive(params: Any, *names: str, allow_zero: bool = False) -> None:
    """Each named field finite and > 0 (>= 0 with ``allow_zero``), else a ParamError that
    says the value."""
    for name in names:
        value = getattr(params, name)
        if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
            raise ParamError(name, f"must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def check_integer(params: Any, minimum: int, *names: str) -> None:
    """Each named field an integer >= ``minimum`` (a bool is not), else a ParamError."""
    for name in names:
        value = getattr(params, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
                value < minimum:
            raise ParamError(name, f"must be an integer >= {minimum}, got {value!r}")


# ----------------------------------------------------------------------------- scenario input
# One set of checks for every reader of scenario input (the loader's sections, the automaton,
# the reference parameters, the graph specs, the obstacle factory). Each takes the value, the
# file and the key path and raises a ScenarioError naming all three. A key path is the dotted
# ``--set`` path (``obstacles.0.center``, ``automaton.vertices.wide.radius``): list entries
# by index, mappings by key, so the key of an error can be pasted into ``--set``.

MISSING: Any = ScenarioError._MISSING

# YAML 1.1 reads 1e-6 (no dot) as a string; scientific notation is accepted as the number.
_SCIENTIFIC = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")


def key_path(key: str | None, part: str | int) -> str:
    """``key`` extended by one mapping key or list index: ``key_path("obstacles", 0)`` is
    ``"obstacles.0"`` (just ``part`` when ``key`` is empty)."""
    return f"{key}.{part}" if key else str(part)


def is_number(value: Any) -> bool:
    """An int or float (a bool is not a number)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and \
        not isinstance(value, (bool, np.bool_))


def _bound(value: float, file: str | None, key: str | None, low: float | None,
           strict: bool) -> None:
    if low is None or (value > low if strict else value >= low):
        return
    if low == 0:
        raise ScenarioError("must be positive" if strict else "must be >= 0", file, key, value)
    raise ScenarioError(f"must be {'>' if strict else '>='} {low:g}", file, key, value)


def as_number(value: Any, file: str | None, key: str | None, *, low: float | None = None,
              strict: bool = False) -> float:
    """``value`` as a finite float, > ``low`` (``strict``) or >= ``low``; a string in
    scientific notation (YAML 1.1's ``1e-6``) counts as its number."""
    if isinstance(value, str) and _SCIENTIFIC.fullmatch(value.strip()):
        value = float(value)
    if not is_number(value):
        raise ScenarioError("must be a number", file, key, value)
    if not math.isfinite(value):
        raise ScenarioError("must be finite (not NaN or inf)", file, key, value)
    _bound(value, file, key, low, strict)
    return float(value)


def as_integer(value: Any, file: str | None, key: str | None, *,
               low: int | None = None) -> int:
    """``value`` as an int >= ``low`` (a float with an integer value counts, a bool not)."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not is_number(value) or isinstance(value, (float, np.floating)):
        raise ScenarioError("must be an integer", file, key, value)
    _bound(int(value), file, key, low, False)
    return int(value)


def as_bool(value: Any, file: str | None, key: str | None) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError("must be true or false", file, key, value)
    return value


def as_str(value: Any, file: str | None, key: str | None) -> str:
    if not isinstance(value, str):
        raise ScenarioError("must be a string", file, key, value)
    return value


def one_of(value: Any, choices: Iterable[Any], file: str | None, key: str | None) -> Any:
    """``value`` if it is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ScenarioError(f"must be one of {', '.join(map(str, choices))}", file, key, value)
    return value


def positive(value: float, file: str | None, key: str | None,
             allow_zero: bool = False) -> float:
    """``value`` if it is > 0 (>= 0 with ``allow_zero``)."""
    _bound(value, file, key, 0.0, not allow_zero)
    return value


def as_vector(value: Any, dim: int, file: str | None, key: str | None,
              allow_empty: bool = False) -> tuple[float, ...]:
    """``value`` as ``dim`` finite numbers (d = agents.dim); ``()`` if empty and allowed."""
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ScenarioError(f"must be a list of {dim} numbers (agents.dim)", file, key, value)
    if allow_empty and len(value) == 0:
        return ()
    if len(value) != dim:
        raise ScenarioError(f"must have {dim} components (agents.dim)", file, key, list(value))
    if not all(is_number(x) and math.isfinite(x) for x in value):
        raise ScenarioError(f"must be a list of {dim} finite numbers", file, key, list(value))
    return tuple(float(x) for x in value)


def as_mapping(value: Any, allowed: Sequence[str] | None, file: str | None,
               key: str | None) -> dict[str, Any]:
    """A copy of the mapping ``value`` ({} for None), every key in ``allowed`` (None: any)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ScenarioError("must be a mapping", file, key, value)
    if allowed is not None:
        for k in value:
            if k not in allowed:
                raise ScenarioError(f"unknown key; allowed: {', '.join(sorted(allowed))}",
                                    file, key_path(key, k), value[k])
    return dict(value)


def convert(tp: Any, value: Any, file: str | None, key: str | None) -> Any:
    """``value`` converted to the annotated field type ``tp`` (float, int, bool, str,
    Optional, tuple[X, ...], fixed tuples, nested dataclasses, mappings)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is float:
        return as_number(value, file, key)
    if tp is int:
        return as_integer(value, file, key)
    if tp is bool:
        return as_bool(value, file, key)
    if tp is str:
        return as_str(value, file, key)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return convert(inner[0], value, file, key)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ScenarioError("must be a list", file, key, value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], x, file, key_path(key, i)) for i, x in enumerate(value))
        return tuple(convert(a, x, file, key_path(key, i))
                     for i, (a, x) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, value, file, key)
    if origin in (Mapping, dict) and not isinstance(value, dict):
        raise ScenarioError("must be a mapping", file, key, value)
    return value


def build_dataclass(cls: type, raw: Any, file: str | None, key: str | None) -> Any:
    """``cls(**raw)`` with every field converted by :func:`convert`; unknown keys, missing
    required keys and wrong types are a ScenarioError naming the key path."""
    raw = as_mapping(raw, None, file, key)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in raw.items():
        if k not in fields:
            raise ScenarioError(f"unknown key; allowed: {', '.join(sorted(fields))}", file,
                                key_path(key, k), v)
        kwargs[k] = convert(hints[k], v, file, key_path(key, k))
    missing = [n for n, f in fields.items() if n not in kwargs
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ScenarioError(f"missing required key {missing[0]!r}", file,
                            key_path(key, missing[0]))
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(str(exc), file, key) from None


def at_most(value: Any, high: float, file: str | None, key: str | None) -> Any:
    """``value`` if every number in it (a number, or a tuple / list of them, nested) is at
    most ``high`` in magnitude: the range the model can take (MuJoCo refuses coordinates
    beyond 1e10, and far smaller sizes already overflow a run)."""
    if isinstance(value, (tuple, list)):
        for i, x in enumerate(value):
            at_most(x, high, file, key_path(key, i))
    elif is_number(value) and abs(value) > high:
        raise ScenarioError(f"must be at most {high:g} in magnitude", file, key, value)
    return value


#: longest name (``name`` of a scenario or a campaign): it becomes a folder name
NAME_MAX = 100
_NAME_FORBIDDEN = set('/\\<>:"|?*')


def safe_name(value: Any, file: str | None, key: str | None) -> str:
    """``value`` if it is safe as one folder name on every platform, else a ScenarioError
    naming ``key``: a string of 1 to :data:`NAME_MAX` characters with no path separator
    (``/``, ``\\``), none of ``<>:"|?*``, no control or format character (newline, NUL,
    bidi override, ...), not starting with a dot or a dash, not starting or ending with a
    space. Names are refused, not rewritten: what the user wrote is the folder's name."""
    name = as_str(value, file, key)
    if not name:
        raise ScenarioError("must not be empty", file, key, value)
    if len(name) > NAME_MAX:
        raise ScenarioError(f"must be at most {NAME_MAX} characters (it names a folder)",
                            file, key, value)
    bad = next((c for c in name if c in _NAME_FORBIDDEN
                or unicodedata.category(c)[0] in "CZ" and c != " "), None)
    if bad is not None:
        raise ScenarioError(f"must not contain {bad!r} (a name becomes one folder name: no "
                            "path separators, control characters or line breaks)", file, key,
                            value)
    if name[0] in ".-" or name != name.strip():
        raise ScenarioError("must not start with a dot or a dash, nor start or end with a "
                            "space (it names a folder)", file, key, value)
    return name


def name_from_stem(stem: str) -> str:
    """A safe name (see :func:`safe_name`) made from a file name's stem, for a scenario
    without a ``name``: every unsafe character becomes ``_``, leading dots and dashes go."""
    out = "".join("_" if c in _NAME_FORBIDDEN or unicodedata.category(c)[0] in "CZ"
                  and c != " " else c for c in stem).strip().lstrip(".-").strip()
    return out[:NAME_MAX] or "scenario"
