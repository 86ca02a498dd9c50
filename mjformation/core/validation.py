"""Parameter checks shared by every controller and the scenario loader.

A check names the field and says the value; the scenario loader adds the file and the key
path (``ScenarioError``), so a bad parameter reads ``file: mpc.horizon = 0: must be ...``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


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
