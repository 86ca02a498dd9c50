"""The public Python API, re-exported by ``mjformation`` (see docs/api.md).

    sc = load_scenario("wave_many", overrides={"mpc.horizon": 5})
    result = run(sc, controller="mpc")                 # RunResult: metrics, trajectory
    sim = Simulation(sc); obs = sim.reset(); obs, info = sim.step()   # step it yourself
    register_controller(MyController)                  # then controller: my_controller

Everything the command line does goes through these functions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from mjformation.controllers import Controller
from mjformation.core.config import Scenario
from mjformation.core.errors import MjformationError, PhysicsError
from mjformation.outputs.run_folder import write_outputs
from mjformation.scenario.load import builtin_scenarios
from mjformation.scenario.load import load_scenario as _load_file
from mjformation.sim.loop import RunResult, simulate


def load_scenario(path_or_name: str | Path,
                  overrides: Mapping[str, Any] | Iterable[str] | None = None) -> Scenario:
    """A validated :class:`Scenario` from a YAML file or a built-in scene name.

    ``overrides``: ``{"mpc.horizon": 5, "obstacles.0.radius": 2}`` or ``["mpc.horizon=5"]``
    (the CLI's ``--set``). Bad input raises :class:`~mjformation.core.errors.ScenarioError`
    naming the file, the dotted key and the value, as the CLI prints it.
    """
    if overrides is None:
        items: list[str] = []
    elif isinstance(overrides, Mapping):
        # a value is written as YAML so the loader reads back exactly that value
        items = [f"{k}={_yaml_value(v)}" for k, v in overrides.items()]
    else:
        items = list(overrides)
    return _load_file(path_or_name, items)


def _yaml_value(value: Any) -> str:
    """``value`` as one line of YAML that reads back as the same value."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10**9).strip()
    return text.removesuffix("...").strip()


def run(scenario: Scenario | str | Path, controller: str | Controller | None = None,
        plant: str | None = None, out: str | Path | None = None, video: bool | None = False,
        progress: bool = False, plots: bool = True) -> RunResult:
    """Run ``scenario`` closed loop to the end; optionally write its run folder.

    Args:
        scenario: a :class:`Scenario`, or a file / built-in name (loaded without overrides).
        controller: a name (built-in, registered, ``module:Class`` or ``file.py:Class``) or an
            instance; default the scenario's. A name takes its parameters from the scenario's
            section of that name.
        plant: ``mujoco`` or ``linear`` (default ``scenario.sim.plant``).
        out: run folder for metrics.json, trajectory.npz, plots and (with ``video``) video.mp4.
        video: render the MP4 into ``out`` (None: the scenario's ``render.enabled``).
        progress: show a progress bar; plots: write the PNG plots into ``out``.

    Returns the :class:`~mjformation.sim.loop.RunResult`. A run stopped by a physics
    divergence or Ctrl-C raises that exception after its outputs are written, with the
    partial result as ``exc.result``; any other failure is in ``result.error`` and
    ``result.metrics["termination"]``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    result, sim = simulate(scenario, controller=controller, plant=plant, progress=progress)
    if out is not None:
        sc = sim.run_scenario
        want_video = sc.render.enabled if video is None else video
        result.out_dir = Path(out)
        result.files = write_outputs(result, sc, sim.obstacles, Path(out), want_video,
                                     plots=plots, supervisor=sim.supervisor)
    error = result.error
    if isinstance(error, (PhysicsError, KeyboardInterrupt)):
        error.result = result  # callers that catch it still get the partial run
        raise error
    if error is not None and not isinstance(error, MjformationError):
        error.result = result
        raise error  # a bug (in a controller, say): the partial run is in error.result
    return result


__all__ = ["RunResult", "Scenario", "builtin_scenarios", "load_scenario", "run"]
