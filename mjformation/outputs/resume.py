"""Checkpoints of a running simulation and ``run --resume``: continue a killed run.

The checkpoint is the trajectory so far (``checkpoint.npz`` in the staging folder, every
``checkpoint_every`` steps), nothing else: a run is deterministic, so resuming re-simulates
the same scenario from step 0 to the checkpoint's step, checks that the re-simulated
trajectory equals the checkpoint bit for bit (every array but the two wall-clock timings),
and goes on from there. Controller and plant state (warm starts, the automaton, the noise
generator, MuJoCo's warm-start accelerations) are thereby exactly those of the killed run,
without pickling anything. The price: resuming costs the simulated time of the checkpointed
steps again (plus the outputs, as for any run).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mjformation.core import trajectory as _trajectory
from mjformation.core.trajectory import ARRAY_FIELDS, Trajectory
from mjformation.outputs.folder import (
    CHECKPOINT,
    MANIFEST,
    RUN_INFO,
    STAGING_SUFFIX,
    OutputError,
    RunFolder,
    latest_trajectory,
    read_json,
    staging_of,
)
from mjformation.sim.simulation import Simulation

#: measured on the machine, not by the run: not compared on resume
TIMING_FIELDS = ("controller_time", "solve_time", "safety_time")
#: every array a trajectory holds (the safety filter's too, where this version has them)
COMPARED = ARRAY_FIELDS + tuple(n for n, _ in getattr(_trajectory, "SAFETY_FIELDS", ()))


class ResumeRefused(OutputError):
    """The re-simulated run does not reproduce the checkpoint (or cannot be set up)."""


def first_difference(now: Trajectory, saved: Trajectory) -> str | None:
    """Where ``now`` (cut to ``saved``'s length) differs from ``saved``, or None."""
    for name in COMPARED:
        if name in TIMING_FIELDS:
            continue
        a, b = getattr(now, name), getattr(saved, name)
        if a.shape != b.shape:
            return f"{name} has shape {a.shape}, the checkpoint {b.shape}"
        if a.dtype.kind != b.dtype.kind or a.tobytes() != b.tobytes():
            rows = [i for i in range(len(a)) if np.asarray(a[i]).tobytes()
                    != np.asarray(b[i]).astype(a.dtype).tobytes()]
            return f"{name} differs first at step {rows[0] if rows else '?'}"
    ev_now = json.dumps(now.events, sort_keys=True, default=str)
    if ev_now != json.dumps(saved.events, sort_keys=True, default=str):
        return "the automaton's events differ"
    return None


def checkpointer(folder: RunFolder, every: int, verify: Trajectory | None = None
                 ) -> Callable[[Simulation], None]:
    """The ``on_step`` hook of :func:`~mjformation.sim.loop.simulate`: a checkpoint every
    ``every`` steps (0: none); with ``verify``, first the check at that checkpoint's step
    (no checkpoint is written before it, so a refused resume leaves the folder as it was)."""
    k0 = verify.steps if verify is not None else 0

    def on_step(sim: Simulation) -> None:
        k = sim.current_step
        if verify is not None and k == k0:
            diff = first_difference(sim.trajectory(), verify)
            if diff is not None:
                raise ResumeRefused(f"{folder.target}: cannot resume: re-simulating steps 0-{k0} "
                                    f"does not reproduce the checkpoint ({diff}); the code, a "
                                    "controller module or the machine's arithmetic changed since")
            folder.checkpoint(sim.trajectory())
            _keep_only(folder.path, (RUN_INFO, CHECKPOINT))
        elif every and k > k0 and k % every == 0 and not sim.done:
            folder.checkpoint(sim.trajectory())

    return on_step


def _keep_only(folder: Path, keep: tuple[str, ...]) -> None:
    """Remove the killed attempt's outputs from the staging folder (they are rewritten)."""
    for entry in os.listdir(folder):
        p = folder / entry
        if entry in keep or entry.startswith(".") or p.is_dir():
            continue
        p.unlink()


def locate(path: str | Path) -> tuple[Path, Path, dict[str, Any], Trajectory | None]:
    """(target, folder holding the run, its run.json, its last trajectory) for ``--resume``;
    OutputError saying exactly why a run cannot be resumed."""
    target = Path(os.path.abspath(os.fspath(path)))
    if target.name.endswith(STAGING_SUFFIX):
        target = target.with_name(target.name[: -len(STAGING_SUFFIX)])
    staging = staging_of(target)
    if staging.is_dir() and not staging.is_symlink():
        source = staging
    elif target.is_dir() and not target.is_symlink():
        man = read_json(target / MANIFEST)
        if man is None:
            raise OutputError(f"{target}: cannot resume: no {staging.name} beside it and no "
                              f"{MANIFEST} in it (not a run folder of this version)")
        if man.get("status") == "complete":
            raise OutputError(f"{target}: nothing to resume: the run is complete "
                              f"({man.get('steps')} steps)")
        if man.get("termination") != "interrupted":
            raise OutputError(f"{target}: cannot resume: the run stopped with "
                              f"{man.get('termination')} ({man.get('message')}), not by a "
                              "signal; it would stop the same way again")
        source = target
    else:
        raise OutputError(f"{target}: nothing to resume: neither it nor {staging.name} exists")
    info = read_json(source / RUN_INFO)
    if info is None:
        raise OutputError(f"{source}: cannot resume: {RUN_INFO} is missing or unreadable")
    if not info.get("recipe"):
        why = info.get("no_recipe") or "the inputs of the run were not recorded"
        raise OutputError(f"{source}: cannot resume: {why}")
    return target, source, info, latest_trajectory(source)
