"""A whole run: a :class:`~mjformation.sim.simulation.Simulation` stepped to the end.

A failure mid-run keeps what was computed: on a PhysicsError, an exception from the
controller, or Ctrl-C, the trajectory up to the last completed step is returned with
``termination`` saying what happened (``physics_error``, ``error``, ``interrupted``) and the
exception in ``RunResult.error``; the caller (:func:`mjformation.api.run`) writes the outputs
and then re-raises PhysicsError / KeyboardInterrupt so the CLI can report them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from mjformation.controllers import Controller
from mjformation.core.config import Scenario
from mjformation.core.errors import MjformationError, PhysicsError
from mjformation.core.trajectory import Trajectory
from mjformation.sim.simulation import Simulation


@dataclass
class RunResult:
    """trajectory: the run (named arrays, :class:`~mjformation.core.trajectory.Trajectory`);
    metrics: the metrics.json dict; out_dir: the run folder (None if nothing was written);
    files: what was written; error: the exception that stopped the run early, if any;
    manifest: the run folder's manifest.json; not_written: files that could not be written,
    with why; medium_error: a disk-full / read-only error met while writing, if any."""

    trajectory: Trajectory
    metrics: dict[str, Any]
    out_dir: Path | None = None
    files: list[Path] = field(default_factory=list)
    error: BaseException | None = None
    manifest: dict[str, Any] | None = None
    not_written: dict[str, str] = field(default_factory=dict)
    medium_error: str | None = None


def simulate(scenario: Scenario, controller: str | Controller | None = None,
             plant: str | None = None, progress: bool = False,
             simulation: Simulation | None = None,
             on_step: Callable[[Simulation], None] | None = None
             ) -> tuple[RunResult, Simulation]:
    """Run ``scenario`` closed loop to its last step (or the first failure).

    ``on_step(sim)`` is called after every step (the run folder's checkpoints); it must only
    read the simulation, so the run is the same with or without it. An exception it raises
    stops the run like one from the step. Returns (result, the Simulation, whose scene,
    obstacles and supervisor the outputs use).
    Bad input (ScenarioError) is raised before any step; failures during the run are in
    ``result.error`` and ``result.metrics["termination"]``.
    """
    sim = simulation or Simulation(scenario, controller=controller, plant=plant)
    sim.reset()
    bar = None
    if progress:
        sc = sim.scenario
        bar = tqdm(total=sim.n_steps, desc=f"{sc.name} [{sim.controller_name}, {sc.sim.plant}]",
                   unit="step", leave=False, dynamic_ncols=True)
    error: BaseException | None = None
    try:
        while not sim.done:
            sim.step()
            if on_step is not None:
                on_step(sim)
            if bar is not None:
                bar.update(1)
    except PhysicsError as exc:  # Simulation.step has recorded the termination
        error = exc
    except KeyboardInterrupt as exc:
        by = getattr(exc, "signal_name", "SIGINT")
        sim.stop("interrupted", f"interrupted ({by}) at control step {sim.current_step}")
        error = exc
    except MjformationError as exc:
        sim.stop("error", str(exc))
        error = exc
    except Exception as exc:  # a controller bug: keep the partial run, then report it
        sim.stop("error", f"{type(exc).__name__}: {exc} (step {sim.current_step})")
        error = exc
    finally:
        if bar is not None:
            bar.close()
    traj = sim.trajectory()
    return RunResult(traj, sim.metrics(traj), error=error), sim
