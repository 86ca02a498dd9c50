"""The public Python API, re-exported by ``mjformation`` (see docs/api.md).

    sc = load_scenario("wave_many", overrides={"mpc.horizon": 5})
    result = run(sc, controller="mpc")                 # RunResult: metrics, trajectory
    sim = Simulation(sc); obs = sim.reset(); obs, info = sim.step()   # step it yourself
    register_controller(MyController)                  # then controller: my_controller

Everything the command line does goes through these functions.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from mjformation.controllers import Controller
from mjformation.core.config import Scenario
from mjformation.core.errors import MjformationError, PhysicsError
from mjformation.core.paths import add_asset_dirs
from mjformation.outputs.folder import (
    DEFAULT_CHECKPOINT_EVERY,
    FORMAT,
    RUN_INFO,
    OutputError,
    RunFolder,
)
from mjformation.outputs.resume import ResumeRefused, checkpointer, locate
from mjformation.outputs.run_folder import scenario_hash, write_outputs
from mjformation.scenario.load import builtin_scenarios
from mjformation.scenario.load import load_scenario as _load_file
from mjformation.sim.loop import RunResult, simulate
from mjformation.sim.simulation import Simulation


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
        progress: bool = False, plots: bool = True, *, overwrite: bool = False,
        checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
        recipe: dict[str, Any] | None = None) -> RunResult:
    """Run ``scenario`` closed loop to the end; optionally write its run folder.

    Args:
        scenario: a :class:`Scenario`, or a file / built-in name (loaded without overrides).
        controller: a name (built-in, registered, ``module:Class`` or ``file.py:Class``) or an
            instance; default the scenario's. A name takes its parameters from the scenario's
            section of that name.
        plant: ``mujoco`` or ``linear`` (default ``scenario.sim.plant``).
        out: run folder for metrics.json, trajectory.npz, plots and (with ``video``) video.mp4,
            written as a transaction (docs/architecture.md, "The run folder"): checked before
            any work (:class:`~mjformation.outputs.folder.OutputError`), staged in
            ``<out>.partial``, finished with manifest.json and renamed into place.
        video: render the MP4 into ``out`` (None: the scenario's ``render.enabled``).
        progress: show a progress bar; plots: write the PNG plots into ``out``.
        overwrite: replace an existing run folder at ``out`` (else it is refused).
        checkpoint_every: save the trajectory so far every this many steps (0: never), so a
            killed run can be continued with :func:`resume`.
        recipe: how to load the scenario again for :func:`resume` (``{"file", "overrides",
            "assets"}``; the CLI passes it); default the scenario's file without overrides,
            which resume accepts only if it gives the same scenario.

    Returns the :class:`~mjformation.sim.loop.RunResult`. A run stopped by a physics
    divergence or a signal (Ctrl-C, also during the outputs) raises that exception after its
    outputs are written, with the partial result as ``exc.result``; any other failure is in
    ``result.error`` and ``result.metrics["termination"]``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if out is None:
        result, sim = simulate(scenario, controller=controller, plant=plant, progress=progress)
        return _raise_or_return(result)
    folder = RunFolder.prepare(out, overwrite=overwrite)
    try:
        sim = Simulation(scenario, controller=controller, plant=plant)
    except BaseException:
        folder.discard()
        raise
    if recipe is None:
        recipe = {"file": scenario.source, "overrides": [], "assets": []}
    info = {"recipe": dict(recipe, controller=controller if isinstance(controller, str) else None,
                           plant=plant)}
    if controller is not None and not isinstance(controller, str):
        info = {"recipe": None, "no_recipe": "the run was started from Python with a "
                "controller object, which cannot be re-created"}
    want_video = scenario.render.enabled if video is None else bool(video)
    return _run_into(folder, sim, info, want_video, plots, progress, checkpoint_every)


def resume(path: str | Path, progress: bool = False) -> RunResult:
    """Continue a killed (or interrupted) run from its last checkpoint, bit-identically.

    ``path``: the run folder given as ``out`` (or its ``.partial`` staging folder). The
    scenario is loaded again as recorded in run.json, re-simulated to the checkpoint (which
    it must reproduce bit for bit) and run to the end; the outputs are written as by
    :func:`run`. Raises :class:`~mjformation.outputs.folder.OutputError` saying why a run
    cannot be resumed.
    """
    target, source, info, saved = locate(path)
    folder = RunFolder.prepare(target, resume=True)
    fresh = folder.path != source
    try:
        recipe = info["recipe"]
        if recipe.get("assets"):
            add_asset_dirs(recipe["assets"])
        try:
            sc = load_scenario(recipe["file"], recipe.get("overrides") or [])
            sim = Simulation(sc, controller=recipe.get("controller"), plant=recipe.get("plant"))
        except MjformationError as exc:
            raise OutputError(f"{target}: cannot resume: the scenario no longer loads: {exc}")
        if scenario_hash(sim.scenario) != info.get("scenario_sha256"):
            raise OutputError(f"{target}: cannot resume: {recipe['file']} with "
                              f"{recipe.get('overrides') or 'no overrides'} is not the scenario "
                              "the run started with (its hash differs)")
        if saved is not None and saved.steps > sim.n_steps:
            raise OutputError(f"{target}: cannot resume: the checkpoint has {saved.steps} steps, "
                              f"the scenario {sim.n_steps}")
    except BaseException:
        folder.discard() if fresh else folder.release()
        raise
    keep = {k: info[k] for k in ("recipe", "no_recipe") if k in info}
    return _run_into(folder, sim, keep, bool(info.get("video")), bool(info.get("plots")),
                     progress, int(info.get("checkpoint_every") or 0), saved, fresh)


def _run_into(folder: RunFolder, sim: Simulation, info: dict[str, Any], video: bool,
              plots: bool, progress: bool, every: int, saved=None, fresh: bool = True
              ) -> RunResult:
    """Simulate into ``folder`` (checkpoints, then the outputs) and finish it."""
    sc = sim.scenario
    run_info = {"format": FORMAT, "target": str(folder.target), "scenario": sc.name,
                "scenario_sha256": scenario_hash(sc), "n_steps": sim.n_steps,
                "controller": sim.controller_name, "plant": sc.sim.plant, "video": video,
                "plots": plots, "checkpoint_every": every, "pid": os.getpid(),
                "resumed_from_step": None if saved is None else saved.steps, **info}
    if not folder.write_json(RUN_INFO, run_info):
        folder.discard() if fresh else folder.release()
        raise OutputError(f"{folder.path}: cannot be written: {folder.not_written[RUN_INFO]}")
    try:
        result, sim = simulate(sc, simulation=sim, progress=progress,
                               on_step=checkpointer(folder, every, saved))
    except BaseException:  # a signal during the set-up: nothing was computed
        folder.discard() if fresh and saved is None else folder.release()
        raise
    if isinstance(result.error, ResumeRefused):  # nothing was written over the checkpoint
        folder.discard() if fresh else folder.release()
        raise result.error
    # progress=True shows the render bar too; False leaves it to the CLI's output options
    result.files = write_outputs(result, sim.run_scenario, sim.obstacles, folder, video,
                                 plots=plots, supervisor=sim.supervisor,
                                 progress=True if progress else None)
    result.out_dir = folder.final
    result.manifest = folder.manifest
    result.not_written = dict(folder.not_written)
    result.medium_error = folder.medium_error  # a failed checkpoint was said when it happened
    if folder.interrupted is not None and result.error is None:
        result.error = folder.interrupted
    return _raise_or_return(result)


def _raise_or_return(result: RunResult) -> RunResult:
    error = result.error
    if isinstance(error, (PhysicsError, KeyboardInterrupt)):
        error.result = result  # callers that catch it still get the partial run
        raise error
    if error is not None and not isinstance(error, MjformationError):
        error.result = result
        raise error  # a bug (in a controller, say): the partial run is in error.result
    return result


__all__ = ["RunResult", "Scenario", "builtin_scenarios", "load_scenario", "resume", "run"]
