"""The ranges a scenario's numbers may take, and what a run may ask of the machine.

Three checks, all made by the loader before any work starts (so ``check`` and ``run`` refuse
the same input), each a one-line :class:`~mjformation.core.errors.ScenarioError`:

- :func:`check_magnitudes`: every number anywhere in the raw scenario (controller and
  reference parameters, the automaton) finite and at most :data:`MAX_MAGNITUDE` in magnitude
  (a ``seed`` up to 2**63 - 1);
- :func:`check_fields`: the fields of the schema within the ranges of :data:`RANGES`
  (lengths and positions up to :data:`MAX_LENGTH`, speeds up to :data:`MAX_SPEED`, the time
  base, counts, the video);
- :func:`check_resources`: the run's size - control steps, physics substeps, trajectory and
  metrics memory, the MPC horizon's QP, video frames and trail geoms - against fixed caps and
  the memory the machine has available, refused with the numbers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

from mjformation.core.config import Scenario
from mjformation.core.errors import ScenarioError
from mjformation.core.validation import at_most, is_number, key_path

MAX_MAGNITUDE = 1e9  # any number in a scenario
MAX_SEED = 2**63 - 1
MAX_LENGTH = 1e6  # positions, centres, sizes [units] (MuJoCo refuses coordinates over 1e10)
MAX_SPEED = 1e6  # velocities, bounds on inputs [units/s, units/s^2]
MAX_AGENTS = 10_000
MAX_STEPS = 10_000_000  # control steps of one run
MAX_SUBSTEPS = 100_000  # physics steps per control period
MAX_PHYSICS_STEPS = 1_000_000_000  # physics steps of one run
MAX_FRAMES = 1_000_000  # video frames of one run (about 9 h at 30 fps)
MAX_TRAIL_GEOMS = 1_000_000  # agents x render.trail: the renderer's line geoms
MAX_QP_VARIABLES = 200_000  # horizon x agents x dim of an MPC
MEMORY_SHARE = 0.8  # of the memory available, the most a run may plan to use

#: per schema section: field -> (low, high); ``low`` None when the loader's own check
#: (positive, >= 0) is the lower bound. Vector fields: every component.
RANGES: dict[str, dict[str, tuple[float | None, float]]] = {
    "sim": {"timestep": (1e-6, 10.0), "control_period": (None, 1e3),
            "steps": (None, MAX_STEPS), "seed": (None, MAX_SEED),
            "velocity_noise": (None, MAX_SPEED)},
    "agents": {"count": (None, MAX_AGENTS), "radius": (None, MAX_LENGTH),
               "mass": (1e-6, 1e6), "max_input": (None, MAX_SPEED),
               "max_velocity": (None, MAX_SPEED), "damping": (None, 1e6),
               "velocity_gain": (None, 1e6)},
    "agents.initial": {"positions": (None, MAX_LENGTH), "velocities": (None, MAX_SPEED),
                       "center": (None, MAX_LENGTH), "radius": (None, MAX_LENGTH),
                       "low": (None, MAX_LENGTH), "high": (None, MAX_LENGTH)},
    "formation": {"radius": (None, MAX_LENGTH), "spacing": (None, MAX_LENGTH),
                  "phase_deg": (None, 1e6), "axis": (None, MAX_LENGTH),
                  "columns": (None, MAX_AGENTS), "offsets": (None, MAX_LENGTH)},
    "reference": {"time_unit": (1e-6, 1e6)},
    "obstacle": {"center": (None, MAX_LENGTH), "radius": (None, MAX_LENGTH),
                 "height": (None, MAX_LENGTH), "half_sizes": (None, MAX_LENGTH),
                 "half_length": (None, MAX_LENGTH), "euler_deg": (None, 1e6),
                 "direction": (None, MAX_LENGTH), "gap": (None, MAX_LENGTH),
                 "wall_length": (None, MAX_LENGTH), "wall_thickness": (None, MAX_LENGTH),
                 "scale": (1e-6, 1e6), "margin": (None, MAX_LENGTH),
                 "velocity": (None, MAX_SPEED)},
    "render": {"fps": (None, 1000), "trail": (None, 10_000), "speed": (1e-3, 1e3)},
}


def check_magnitudes(raw: Any, file: str, key: str | None = None, depth: int = 0) -> None:
    """Every number in ``raw`` (nested mappings and lists) finite and at most MAX_MAGNITUDE
    in magnitude (MAX_SEED for a key named ``seed``)."""
    if depth > 64:
        raise ScenarioError("nested too deeply (or refers to itself)", file, key)
    if isinstance(raw, Mapping):
        for k, v in raw.items():
            check_magnitudes(v, file, key_path(key, k), depth + 1)
    elif isinstance(raw, (list, tuple)):
        for i, v in enumerate(raw):
            if is_number(v):  # a vector: the error names the list, as the vector checks do
                _check_number(v, file, key, raw)
            else:
                check_magnitudes(v, file, key_path(key, i), depth + 1)
    elif is_number(raw):
        _check_number(raw, file, key, raw)


def _check_number(x: float, file: str, key: str | None, shown: Any) -> None:
    if not math.isfinite(x):
        raise ScenarioError("must be finite (not NaN or inf)", file, key, shown)
    high = MAX_SEED if str(key).rsplit(".", 1)[-1] == "seed" else MAX_MAGNITUDE
    if abs(x) > high:
        raise ScenarioError(f"must be at most {high:g} in magnitude", file, key, shown)


def check_fields(section: str, obj: Any, file: str, key: str) -> None:
    """The fields of ``obj`` (a schema dataclass) within ``RANGES[section]``; ``key``: its
    key path (``sim``, ``obstacles.3``)."""
    for name, (low, high) in RANGES[section].items():
        value = getattr(obj, name)
        at_most(value, high, file, key_path(key, name))
        if low is not None and is_number(value) and value < low:
            raise ScenarioError(f"must be at least {low:g}", file, key_path(key, name), value)


def available_memory() -> int | None:
    """Bytes of memory available to a new run (Linux MemAvailable, else the physical
    memory), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def memory_estimate(scenario: Scenario, horizon: int | None) -> dict[str, float]:
    """Bytes a run plans to hold at its peak: the trajectory's arrays, the metrics' pairwise
    agent distances over the whole run, an MPC's dense QP (horizon x agents x dim squared)."""
    t1, n, d = scenario.sim.steps + 1, scenario.agents.count, scenario.agents.dim
    out = {"trajectory": 8.0 * t1 * (7 * n * d + 40),
           "metrics": 8.0 * t1 * n * n * (d + 2)}
    if horizon:
        out["QP"] = 16.0 * (horizon * n * d) ** 2
    return out


def check_resources(scenario: Scenario, controller_params: Any, file: str) -> None:
    """Refuse a run bigger than the caps of this module or the machine's memory."""
    sim, ag, rc = scenario.sim, scenario.agents, scenario.render
    substeps = sim.substeps
    if substeps > MAX_SUBSTEPS:
        raise ScenarioError(f"{substeps} physics substeps per control period (control_period"
                            f" / timestep); at most {MAX_SUBSTEPS}", file, "sim.timestep",
                            sim.timestep)
    if sim.steps * substeps > MAX_PHYSICS_STEPS:
        raise ScenarioError(f"{sim.steps} steps x {substeps} substeps = "
                            f"{sim.steps * substeps:.3g} physics steps; at most "
                            f"{MAX_PHYSICS_STEPS:.0e}", file, "sim.steps", sim.steps)
    horizon = getattr(controller_params, "horizon", None)
    if isinstance(horizon, int) and horizon * ag.count * ag.dim > MAX_QP_VARIABLES:
        raise ScenarioError(f"an MPC of {horizon} steps x {ag.count} agents x {ag.dim}-D = "
                            f"{horizon * ag.count * ag.dim} QP variables; at most "
                            f"{MAX_QP_VARIABLES}", file, f"{scenario.controller}.horizon",
                            horizon)
    if rc.enabled:
        frames = math.floor(sim.duration * rc.fps / rc.speed) + 1
        if frames > MAX_FRAMES:
            raise ScenarioError(f"{frames:.3g} video frames (duration {sim.duration:g} s x fps "
                                f"/ speed); at most {MAX_FRAMES:.0e} (or render.enabled: "
                                "false)", file, "render.fps", rc.fps)
        if rc.trail * ag.count > MAX_TRAIL_GEOMS:
            raise ScenarioError(f"{rc.trail} trail frames x {ag.count} agents = "
                                f"{rc.trail * ag.count} trail geoms; at most "
                                f"{MAX_TRAIL_GEOMS}", file, "render.trail", rc.trail)
    need = memory_estimate(scenario, horizon if isinstance(horizon, int) else None)
    have = available_memory()
    total = sum(need.values())
    if have is not None and total > MEMORY_SHARE * have:
        parts = ", ".join(f"{k} {_gib(v)}" for k, v in need.items())
        raise ScenarioError(f"the run needs about {_gib(total)} of memory ({parts}); the "
                            f"machine has {_gib(have)} available", file, "agents.count",
                            ag.count)
