"""Exports beside the run's own files: the scene as MJCF (``scene.xml``, with its mesh files)
and the per-step trajectory table (``trajectory.csv``, ``run --export csv``).

``scene.xml`` is the scene the MuJoCo plant steps (built by
:func:`mjformation.scene.builder.build_scene` from the run's initial positions): it opens in
MuJoCo's viewer (``python -m mujoco.viewer --mjcf RUN/scene.xml``) and, stepped from the saved
initial state with the logged commands (``ctrl = mass * u`` for a double integrator), gives the
positions of trajectory.npz.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence

from mjformation.core.trajectory import Trajectory
from mjformation.outputs.folder import ASSET_NAME, RunFolder
from mjformation.scene.builder import build_scene

EXPORTS = ("csv",)
AXES = "xyz"


def scene_xml(scenario, obstacles: Sequence, traj: Trajectory) -> tuple[bytes, dict[str, bytes]]:
    """(MJCF text, its asset files by name) of the plant's scene for ``traj``'s start."""
    scene = build_scene(scenario, obstacles, initial_positions=traj.positions[0])
    root = scene.root
    return root.to_xml_string().encode(), dict(root.get_assets())


def write_scene(folder: RunFolder, scenario, obstacles: Sequence, traj: Trajectory) -> str:
    """Write scene.xml (and its asset files) into ``folder``; why not, or ''."""
    try:
        xml, assets = scene_xml(scenario, obstacles, traj)
    except Exception as exc:  # an export must never lose the run  # noqa: BLE001
        why = f"{type(exc).__name__}: {exc}"
        folder.fail("scene.xml", why)
        return why
    for name, data in assets.items():
        if not ASSET_NAME.match(name) or not folder.write_bytes(name, data):
            why = folder.not_written.get(name, f"asset {name!r}: not a file name")
            folder.fail("scene.xml", why)
            return why
    return "" if folder.write_bytes("scene.xml", xml) else folder.not_written["scene.xml"]


def trajectory_csv(traj: Trajectory) -> bytes:
    """One row per control step and agent: t, agent, position, velocity, the command applied
    from that step (empty at the last state), the controller's status of that step."""
    d = traj.dim
    head = (["t", "agent"] + [AXES[k] for k in range(d)] + [f"v{AXES[k]}" for k in range(d)]
            + [f"u{AXES[k]}" for k in range(d)] + ["status"])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    T = traj.steps
    n = traj.positions.shape[1]
    for k in range(T + 1):
        t = f"{float(traj.t[k]):.10g}"
        status = str(traj.status[k]) if k < len(traj.status) else ""
        for i in range(n):
            u = ([repr(float(x)) for x in traj.commands[k, i]] if k < len(traj.commands)
                 else [""] * d)
            w.writerow([t, i, *(repr(float(x)) for x in traj.positions[k, i]),
                        *(repr(float(x)) for x in traj.velocities[k, i]), *u, status])
    return buf.getvalue().encode()


def write_csv(folder: RunFolder, traj: Trajectory) -> str:
    """Write trajectory.csv into ``folder``; why not, or ''."""
    try:
        data = trajectory_csv(traj)
    except Exception as exc:  # noqa: BLE001
        why = f"{type(exc).__name__}: {exc}"
        folder.fail("trajectory.csv", why)
        return why
    ok = folder.write_bytes("trajectory.csv", data)
    return "" if ok else folder.not_written["trajectory.csv"]


__all__ = ["ASSET_NAME", "EXPORTS", "scene_xml", "trajectory_csv", "write_csv", "write_scene"]
