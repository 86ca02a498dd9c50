"""What a worker does with one RunSpec: run it and return a record (never raise).

This is the only function the executors ship to other processes or Ray workers, so it imports
what it needs inside and returns plain JSON-able data.
"""

from __future__ import annotations

import hashlib
import os
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from mjformation.api import run
from mjformation.campaign.spec import RunSpec
from mjformation.campaign.store import versions
from mjformation.core.errors import PhysicsError
from mjformation.qp.active_set import ActiveSetQp
from mjformation.scenario.load import load_scenario

# Metrics that measure the machine, not the run: left out of determinism comparisons.
TIMING_KEYS = ("controller_time", "wall_time_s", "real_time_factor")


_WARM: dict[str, float] = {}


def warm_up_kernels() -> float:
    """Compile (or load from numba's cache) the active-set QP kernel once per process, before
    any timed run, so that no run's ``time_s`` carries the one-time compilation. Returns the
    seconds it took the first time in this process, 0 after (a tiny 1-variable QP: no result
    depends on it)."""
    if "active_set" in _WARM:
        return 0.0
    t0 = time.perf_counter()
    one = np.ones(1)
    qp = ActiveSetQp(np.zeros(1, np.int64), np.zeros(1, np.int64), (1, 1), 0, one, one)
    qp.solve(one, one, -one, one, np.zeros(1))
    _WARM["active_set"] = time.perf_counter() - t0
    return _WARM["active_set"]


def execute_spec(spec_dict: dict[str, Any], run_dir: str | None = None) -> dict[str, Any]:
    """Run one spec; return {key, spec, status ok|failed, metrics, error, ...}. The first run
    of a worker first warms the compiled kernels up (``kernel_warmup_s`` in its record)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    warmup = warm_up_kernels()

    spec = RunSpec.from_dict(spec_dict)
    record: dict[str, Any] = {"key": spec.key, "spec": spec.to_dict(), "versions": versions(),
                              "started_at": time.time()}
    if warmup:
        record["kernel_warmup_s"] = warmup
    t0 = time.perf_counter()
    try:
        overrides = spec.all_overrides()
        if spec.controller:
            overrides.append(f"controller={spec.controller}")
        if spec.plant:
            overrides.append(f"sim.plant={spec.plant}")
        sc = load_scenario(spec.scenario, overrides)
        out = Path(run_dir) / spec.key if (run_dir and spec.video) else None
        try:
            # the campaign owns run_dir/<key>: a rerun (--resume) replaces its own folder
            result = run(sc, out=out, video=spec.video, plots=spec.video, overwrite=True,
                         checkpoint_every=0)
        except PhysicsError as exc:  # keep the partial run's metrics
            result = exc.result
        traj = result.trajectory
        record["metrics"] = result.metrics
        record["trajectory_sha256"] = hashlib.sha256(
            traj.positions.tobytes() + traj.commands.tobytes()).hexdigest()
        record["status"] = "ok" if result.metrics["termination"] == "completed" else "failed"
        if record["status"] == "failed":
            record["error"] = result.metrics.get("message", "")
        if out is not None:
            record["run_dir"] = str(out)
    except Exception as exc:  # a failing run is data; the campaign goes on
        record["status"] = "failed"
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["traceback"] = traceback.format_exc()
    record["wall_time_s"] = time.perf_counter() - t0
    record["finished_at"] = time.time()
    return record
