"""Controllers: the interface (:class:`Controller`) and the registry of names.

Built-in controller modules are imported lazily, so a controller's heavy dependency (CasADi
for ``mpc_nlp``) costs nothing until it is used.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mjformation.controllers.base import Controller
from mjformation.controllers.registry import (
    BUILTIN,
    DESCRIPTIONS,
    ENTRY_POINT_GROUP,
    UnknownControllerError,
    controller_class,
    controller_name,
    controller_names,
    describe_controller,
    register_controller,
)


def make_controller(name: str, params: Mapping[str, Any] | None = None) -> Controller:
    """An instance of controller ``name`` with ``params`` (defaults for missing keys)."""
    return controller_class(name)(dict(params or {}))


__all__ = ["BUILTIN", "DESCRIPTIONS", "ENTRY_POINT_GROUP", "Controller",
           "UnknownControllerError", "controller_class", "controller_name", "controller_names",
           "describe_controller", "make_controller", "register_controller"]
