"""Video rendering speed: ms per frame of VideoRecorder.capture, fast vs pretty preset.

A 5-agent 2-D scene with 5 cylinder obstacles, 300 frames at 640x480 from the top camera with
60-frame trails, formation links and a caption. A frame's time covers everything the loop pays
for: slot markers, kinematics, scene update, overlays, GL render and read-back, caption, and the
hand-off to the ffmpeg pipe (the encoder itself runs in its own process). Prints medians and
the fast/pretty ratio; target: fast >= 30 frames/s on 2 CPU cores with Mesa llvmpipe (EGL).

Run: ``MUJOCO_GL=egl python bench/bench_render.py [--frames 300]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mjformation.render import check_gl  # first: defaults MUJOCO_GL before mujoco loads

# isort: split
import mujoco
import numpy as np

from mjformation.core.config import (
    AgentsConfig,
    FormationConfig,
    ObstacleConfig,
    ReferenceConfig,
    RenderConfig,
    Scenario,
    SimConfig,
)
from mjformation.render.video import VideoRecorder
from mjformation.scenario.obstacles import from_config
from mjformation.scene import build_scene

N_AGENTS = 5


def scenario(quality: str) -> Scenario:
    cylinders = tuple(
        ObstacleConfig(kind="cylinder", name=f"cyl{k}", center=(6.0 + 7.0 * k, 4.0 * (-1) ** k),
                       radius=1.0 + 0.2 * k, margin=0.5)
        for k in range(5))
    return Scenario(
        name="bench_render", source="<bench>", sim=SimConfig(steps=300),
        agents=AgentsConfig(count=N_AGENTS, dim=2, radius=0.5), formation=FormationConfig(),
        reference=ReferenceConfig(), obstacles=cylinders, controller="lqr",
        controller_params={},
        render=RenderConfig(camera="top", quality=quality, width=640, height=480, fps=30,
                            trail=60))


def run(quality: str, frames: int) -> tuple[np.ndarray, float, int]:
    """Per-frame capture times [s], the save time [s] and the saved frame count."""
    sc = scenario(quality)
    obstacles = [o for c in sc.obstacles for o in from_config(c, 2)]
    angles = 2 * np.pi * np.arange(N_AGENTS) / N_AGENTS
    offsets = 3.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    dt = 0.1

    def centre(t: float) -> np.ndarray:
        return np.array([1.2 * t, 3.0 * np.sin(0.4 * t)])

    scene = build_scene(sc, obstacles, centre(0.0) + offsets,
                        extent=((-4.0, -7.0), (1.2 * frames * dt + 4.0, 7.0)))
    data = mujoco.MjData(scene.model)
    links = [(i, (i + 1) % N_AGENTS) for i in range(N_AGENTS)]
    times = np.empty(frames)
    with VideoRecorder(scene.model, scene, sc.render, dt_frame=dt) as rec:
        for k in range(frames):
            t = k * dt
            slots = centre(t) + offsets
            data.time = t
            data.qpos[scene.qpos_adr] = slots + 0.3 * np.sin(t + angles)[:, None]
            start = time.perf_counter()
            rec.capture(data, slots, centre(t), caption=f"mode: circle   t = {t:6.2f} s",
                        links=links)
            times[k] = time.perf_counter() - start
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            saved = rec.save(Path(tmp) / f"{quality}.mp4")
            save_time = time.perf_counter() - start
    return times, save_time, saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    backend = check_gl()
    print(f"backend MUJOCO_GL={backend}, {args.frames} frames at 640x480, top camera, "
          f"{N_AGENTS} agents, 5 cylinders, trail 60")
    medians = {}
    for quality in ("fast", "pretty"):
        times, save_time, saved = run(quality, args.frames)
        warm = times[5:]  # the first frames include GL/shader warm-up
        medians[quality] = float(np.median(warm))
        print(f"{quality:>6}: median {1e3 * medians[quality]:6.1f} ms/frame "
              f"({1.0 / medians[quality]:5.1f} frames/s), p90 "
              f"{1e3 * np.percentile(warm, 90):6.1f} ms, first {1e3 * times[0]:6.1f} ms, "
              f"save {save_time:5.2f} s for {saved} frames")
    ratio = medians["pretty"] / medians["fast"]
    print(f"fast/pretty speed ratio: {ratio:4.1f}x (pretty ms / fast ms)")
    verdict = "meets" if medians["fast"] <= 1.0 / 30.0 else "MISSES"
    print(f"fast preset {verdict} the 30 frames/s target")


if __name__ == "__main__":
    main()
