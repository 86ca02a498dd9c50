"""mjformation: multi-agent formation control with obstacle avoidance in MuJoCo.

The public API (docs/api.md)::

    import mjformation as mjf
    sc = mjf.load_scenario("wave_many", overrides={"mpc.horizon": 5})
    result = mjf.run(sc, controller="mpc")        # .metrics, .trajectory
    sim = mjf.Simulation(sc)                      # .reset(seed), .step(command), .render()
    mjf.register_controller(MyController)

Names are imported on first use (PEP 562), so ``import mjformation`` is cheap and sets the
off-screen GL backend before anything imports mujoco.
"""

from __future__ import annotations

import importlib
from typing import Any

from mjformation.core.gl_env import default_gl_env as _default_gl_env

# MuJoCo picks its GL backend when first imported: default to off-screen EGL before any
# submodule (or a user's script) imports mujoco.
_default_gl_env()

from mjformation.core.version import __version__  # noqa: E402

_EXPORTS = {
    "load_scenario": "mjformation.api",
    "run": "mjformation.api",
    "builtin_scenarios": "mjformation.api",
    "RunResult": "mjformation.sim.loop",
    "Simulation": "mjformation.sim.simulation",
    "StepInfo": "mjformation.sim.simulation",
    "Scenario": "mjformation.core.config",
    "Trajectory": "mjformation.core.trajectory",
    "Observation": "mjformation.core.types",
    "Command": "mjformation.core.types",
    "SolveInfo": "mjformation.core.types",
    "RefSample": "mjformation.core.types",
    "AgentModel": "mjformation.core.types",
    "ControlSetup": "mjformation.core.types",
    "Controller": "mjformation.controllers.base",
    "register_controller": "mjformation.controllers.registry",
    "controller_names": "mjformation.controllers.registry",
    "param": "mjformation.core.validation",
    "ParamError": "mjformation.core.validation",
    "MjformationError": "mjformation.core.errors",
    "ScenarioError": "mjformation.core.errors",
    "PhysicsError": "mjformation.core.errors",
    "SolverError": "mjformation.core.errors",
    "RenderError": "mjformation.core.errors",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mjformation' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
