"""Controllers, by name. Modules are imported lazily, so a controller's heavy dependency
(CasADi for ``mpc_nlp``) costs nothing until it is used."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from mjformation.controllers.base import Controller
from mjformation.core.types import (
    ACCELERATION,
    VELOCITY,
    AgentModel,
    Command,
    ControlSetup,
    Observation,
    RefSample,
    SolveInfo,
)

CONTROLLERS: dict[str, str] = {
    "lqr": "mjformation.controllers.lqr:LqrController",
    "clf_cbf": "mjformation.controllers.clf_cbf:ClfCbfController",
    "clf_cbf_thesis": "mjformation.controllers.thesis.clf_cbf:ClfCbfThesisController",
    "mpc": "mjformation.controllers.mpc:MpcController",
    "mpc_thesis": "mjformation.controllers.thesis.mpc:MpcThesisController",
    "mpc_nlp": "mjformation.controllers.mpc_nlp:MpcNlpController",
    "hinf": "mjformation.controllers.hinf:HinfController",
}

DESCRIPTIONS: dict[str, str] = {
    "lqr": "per-agent discrete LQR tracking the slots (thesis option: its plant and weights)",
    "clf_cbf": "CLF-CBF QP with discrete high-order CBFs for obstacles and agents (OSQP)",
    "clf_cbf_thesis": "the thesis' CLF-CBF QP exactly as written (no decay, circles only)",
    "mpc": "sparse MPC with tangent-plane obstacle half-spaces from the shifted plan (OSQP)",
    "mpc_thesis": "the thesis' MPC with Algorithm 2.1 (pre-run tangent planes, noise)",
    "mpc_nlp": "nonlinear MPC with exact obstacle constraints (CasADi + IPOPT), the reference",
    "hinf": "H-infinity potential-field formation control with surface-integral repulsion",
}


def controller_class(name: str) -> type[Controller]:
    """The class registered as ``name`` (KeyError for an unknown name)."""
    module, cls = CONTROLLERS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_controller(name: str, params: Mapping[str, Any] | None = None) -> Controller:
    """An instance of controller ``name`` with ``params`` (defaults for missing keys)."""
    return controller_class(name)(dict(params or {}))


__all__ = ["ACCELERATION", "VELOCITY", "AgentModel", "Command", "Controller", "ControlSetup",
           "Observation", "RefSample", "SolveInfo", "CONTROLLERS", "DESCRIPTIONS",
           "controller_class", "make_controller"]
