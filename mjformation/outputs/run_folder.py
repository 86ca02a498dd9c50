"""The run folder: metrics.json, trajectory.npz, events.json, scenario.json, plots, video.mp4.

The video is a replay of the logged trajectory through the same MJCF scene, so rendering never
holds the physics back and the video shows exactly what the metrics measured (also for the
linear plant and for a run cut short). Between control samples the position is the cubic
Hermite interpolant of (p_k, v_k, p_k+1, v_k+1), which is exact for a double integrator under
zero-order hold (the path within a step is a quadratic).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from mjformation.core.errors import RenderError
from mjformation.core.trajectory import Trajectory
from mjformation.render.plots import plot_run
from mjformation.render.video import VideoRecorder
from mjformation.scene.builder import build_scene


def hermite(traj: Trajectory, t: float) -> tuple[np.ndarray, int]:
    """(positions (N, d) at time t, control step k with t in [t_k, t_k+1])."""
    dt = traj.dt
    T = traj.steps
    k = min(int(math.floor(t / dt + 1e-9)), max(T - 1, 0))
    if T == 0:
        return traj.positions[0], 0
    s = min(max((t - k * dt) / dt, 0.0), 1.0)
    p0, p1 = traj.positions[k], traj.positions[k + 1]
    if traj.command_kind == "velocity":
        return p0 + s * (p1 - p0), k
    v0, v1 = traj.velocities[k], traj.velocities[k + 1]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * p0 + h10 * dt * v0 + h01 * p1 + h11 * dt * v1, k


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def render_replay(traj: Trajectory, scenario, obstacles: Sequence, path: Path,
                  controller: str = "", supervisor=None) -> int:
    """Render ``traj`` to an MP4 at ``path``; returns the number of frames."""
    rc = scenario.render
    scene = build_scene(scenario, obstacles, initial_positions=traj.positions[0],
                        extent=_extent(traj))
    data = mujoco.MjData(scene.model)
    frame_dt = rc.speed / rc.fps  # simulated seconds per video frame
    duration = traj.steps * traj.dt
    n_frames = int(math.floor(duration / frame_dt + 1e-9)) + 1
    recorder = VideoRecorder(scene.model, scene, rc, frame_dt)
    qpos_adr = np.asarray(scene.qpos_adr)
    moving = len(getattr(scene, "moving_mocap_ids", ())) > 0
    n = traj.n_agents
    ring = [(i, (i + 1) % n) for i in range(n)] if n > 2 else ([(0, 1)] if n == 2 else [])
    try:
        for f in range(n_frames):
            t = f * frame_dt
            pos, k = hermite(traj, t)
            data.qpos[qpos_adr] = pos
            if moving:
                scene.set_moving_obstacles(data, t)
            mujoco.mj_forward(scene.model, data)
            kk = min(int(round(t / traj.dt)), traj.steps)
            mode = str(traj.modes[kk]) if len(traj.modes) else ""
            links = supervisor.links(mode) if supervisor is not None else ring
            caption = f"{scenario.name} | {controller} | t = {t:6.1f} s"
            if mode:
                caption += f" | mode: {mode}"
            # the follow camera tracks the agents (a drift-driven reference centre may not move)
            recorder.capture(data, traj.ref_positions[kk], pos.mean(axis=0), caption=caption,
                             links=links)
    finally:
        frames = recorder.save(path)
    return frames


def _extent(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    pts = np.concatenate([traj.positions.reshape(-1, traj.dim),
                          traj.ref_positions.reshape(-1, traj.dim)])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    return pts.min(axis=0), pts.max(axis=0)


def write_outputs(result, scenario, obstacles: Sequence, out_dir: Path, video: bool,
                  plots: bool = True, supervisor=None) -> list[Path]:
    """Write the run folder; a failing plot or video is reported in metrics, not fatal."""
    out_dir.mkdir(parents=True, exist_ok=True)
    traj, metrics = result.trajectory, result.metrics
    files = [traj.save(out_dir / "trajectory.npz")]
    (out_dir / "scenario.json").write_text(json.dumps(_jsonable(scenario), indent=2))
    files.append(out_dir / "scenario.json")
    (out_dir / "events.json").write_text(json.dumps(_jsonable(traj.events), indent=2))
    files.append(out_dir / "events.json")
    if plots and traj.steps > 0:
        try:
            files += plot_run(traj, obstacles, out_dir, title=f"{scenario.name} "
                              f"[{metrics['controller']}, {metrics['plant']}]")
        except Exception as exc:  # plots are a convenience; never lose the run for them
            metrics["plot_error"] = f"{type(exc).__name__}: {exc}"
    if video and traj.steps > 0:
        try:
            frames = render_replay(traj, scenario, obstacles, out_dir / "video.mp4",
                                   metrics["controller"], supervisor)
            metrics["video"] = {"path": "video.mp4", "frames": frames,
                                "fps": scenario.render.fps}
            files.append(out_dir / "video.mp4")
        except RenderError as exc:
            metrics["video"] = {"error": str(exc)}
    (out_dir / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2))
    files.append(out_dir / "metrics.json")
    return files
