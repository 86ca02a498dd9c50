"""Off-screen MP4 video of a run: MuJoCo frames with slot markers, trails, links and a caption.

Per frame (:meth:`VideoRecorder.capture`): the slot markers' mocap bodies are moved to the
current slots, ``mujoco.Renderer.update_scene`` fills the scene from the model, then overlay
geoms are appended to ``renderer.scene`` (so MuJoCo draws them with the same lighting and depth
test): agent trails as connectors between the agents' last ``render.trail`` frame positions
(alpha fading linearly from 0 to 0.8 along the trail), drawn as GL lines rather than capsules:
with the software GL (llvmpipe) 300 blended capsules cost about 80 ms a frame (fast preset) and
200 ms (pretty), 300 lines about 3 ms. Formation links are thin opaque capsules. The
caption is drawn with PIL into the image afterwards. Frames are piped to ffmpeg (mediapy) as
they come, so memory stays bounded for long runs; :meth:`VideoRecorder.save` finishes the file.

Frame timing: a frame is due every ``dt_frame`` simulated seconds (:meth:`VideoRecorder.due`);
at ``render.fps`` playback the video runs 1 / (dt_frame fps) times real time.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import imageio_ffmpeg
import mediapy
import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mjformation.core.config import CAMERAS, RenderConfig
from mjformation.render.gl import active_backend, render_error
from mjformation.scene.builder import Scene

TRAIL_ALPHA = 0.8  # alpha of the newest trail segment
TRAIL_LINE_PX = 3.0  # trail line width [px] at 480 px image height
LINK_WIDTH = 0.08  # link capsule radius / agent radius
LINK_RGBA = np.array([0.3, 0.3, 0.35, 1.0], np.float32)  # opaque: half the cost of blended
FOLLOW_ELEVATION = -60.0  # [deg]
FOLLOW_AZIMUTH = 90.0  # [deg]
FOLLOW_SMOOTHING = 0.15  # per-frame blend of the follow camera's distance towards its target


def _ensure_ffmpeg() -> None:
    """Point mediapy at imageio-ffmpeg's bundled binary (no system ffmpeg needed)."""
    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def make_renderer(model: mujoco.MjModel, height: int, width: int,
                  max_geom: int = 10000) -> mujoco.Renderer:
    """``mujoco.Renderer``, turning a GL failure into a RenderError that says how to fix it."""
    try:
        return mujoco.Renderer(model, height, width, max_geom=max_geom)
    except ValueError:
        raise  # frame bigger than the model's off-screen buffer: a caller bug, not GL
    except Exception as err:  # noqa: BLE001  (GL context errors come in many types)
        raise render_error(active_backend(), f"{type(err).__name__}: {err}") from err


class VideoRecorder:
    """Renders frames of a scene and encodes them as an MP4.

    Args:
        model: the compiled model (``scene.model``, or a model compiled from ``scene.root``).
        scene: the :class:`~mjformation.scene.builder.Scene` (index maps, colours, quality).
        render_cfg: the scenario's render section (camera, width, height, fps, trail).
        dt_frame: simulated time between frames [s].
    """

    def __init__(self, model: mujoco.MjModel, scene: Scene, render_cfg: RenderConfig,
                 dt_frame: float):
        if dt_frame <= 0:
            raise ValueError(f"dt_frame must be > 0, got {dt_frame}")
        if render_cfg.camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {render_cfg.camera!r}")
        self.model, self.scene, self.cfg, self.dt_frame = model, scene, render_cfg, dt_frame
        n = scene.n_agents
        self._trail_len = max(int(render_cfg.trail), 0)
        max_geom = (model.ngeom + n * max(self._trail_len - 1, 0) + n * (n - 1) // 2 + 64)
        self._renderer = make_renderer(model, render_cfg.height, render_cfg.width, max_geom)
        self._geoms = self._renderer.scene.geoms  # the tuple is rebuilt on every access
        self._option = mujoco.MjvOption()
        flags = self._renderer.scene.flags
        pretty = scene.quality == "pretty"
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = pretty
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = pretty
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._camera: str | mujoco.MjvCamera = render_cfg.camera
        self._follow_distance: float | None = None
        if render_cfg.camera == "follow":
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.azimuth, cam.elevation = FOLLOW_AZIMUTH, FOLLOW_ELEVATION
            self._camera = cam
        self._trail = np.zeros((max(self._trail_len, 1), n, 3))
        self._trail_count = 0  # frames stored in the ring buffer (<= trail)
        self._trail_head = 0  # ring index of the next write
        self._trail_rgba = np.empty((max(self._trail_len - 1, 0), n, 4), np.float32)
        if self._trail_len > 1:
            fade = TRAIL_ALPHA * np.linspace(0.0, 1.0, self._trail_len)[1:]
            self._trail_rgba[..., :3] = scene.colors[None, :, :3]
            self._trail_rgba[..., 3] = fade[:, None]
        self._eye9 = np.eye(3).reshape(9)
        self._font = None
        self._writer = None
        self._tmp_dir: str | None = None
        self._saved = False
        self.n_frames = 0
        self.frame_times: list[float] = []
        self.last_frame: np.ndarray | None = None

    # ----------------------------------------------------------------------------- timing
    def due(self, t: float) -> bool:
        """Whether simulated time t [s] has reached the next frame time n_frames dt_frame."""
        return t >= self.n_frames * self.dt_frame - 1e-9 * self.dt_frame

    # ---------------------------------------------------------------------------- drawing
    def _push_trail(self, positions: np.ndarray) -> None:
        if self._trail_len == 0:
            return
        self._trail[self._trail_head] = positions
        self._trail_head = (self._trail_head + 1) % self._trail_len
        self._trail_count = min(self._trail_count + 1, self._trail_len)

    def _add_connectors(self, kind: int, width: float, starts: np.ndarray, ends: np.ndarray,
                        rgba: np.ndarray) -> None:
        """Append connector geoms starts[k] -> ends[k] (K, 3) with colours rgba (K, 4)."""
        scn = self._renderer.scene
        k0 = scn.ngeom
        room = scn.maxgeom - k0
        count = min(len(starts), room)
        size = np.zeros(3)
        for k in range(count):  # MjvGeom has no vectorised setter; this is ~2 us per geom
            g = self._geoms[k0 + k]
            mujoco.mjv_initGeom(g, kind, size, starts[k], self._eye9, rgba[k])
            mujoco.mjv_connector(g, kind, width, starts[k], ends[k])
            g.category = mujoco.mjtCatBit.mjCAT_DECOR
            g.castshadow = False
        scn.ngeom = k0 + count

    def _draw_trails(self) -> None:
        m = self._trail_count
        if m < 2:
            return
        order = (self._trail_head - m + np.arange(m)) % self._trail_len  # oldest first
        pts = self._trail[order]  # (m, N, 3)
        rgba = self._trail_rgba[-(m - 1):]  # newest segments get the highest alpha
        width = TRAIL_LINE_PX * max(self.cfg.height / 480.0, 1.0)
        self._add_connectors(mujoco.mjtGeom.mjGEOM_LINE, width, pts[:-1].reshape(-1, 3),
                             pts[1:].reshape(-1, 3), rgba.reshape(-1, 4))

    def _draw_links(self, positions: np.ndarray, links: Sequence[tuple[int, int]]) -> None:
        if not len(links):
            return
        pairs = np.asarray(links, dtype=int).reshape(-1, 2)
        rgba = np.broadcast_to(LINK_RGBA, (len(pairs), 4))
        self._add_connectors(mujoco.mjtGeom.mjGEOM_CAPSULE, LINK_WIDTH * self._agent_radius,
                             positions[pairs[:, 0]], positions[pairs[:, 1]], rgba)

    @property
    def _agent_radius(self) -> float:
        return float(self.model.geom_size[self.scene.agent_geom_ids[0], 0]) \
            if self.scene.n_agents else 0.1

    def _update_follow(self, centre3: np.ndarray, positions: np.ndarray) -> None:
        cam = self._camera
        assert isinstance(cam, mujoco.MjvCamera)
        spread = float(np.abs(positions - centre3).max()) if len(positions) else 1.0
        fovy = float(self.model.vis.global_.fovy)
        target = 1.6 * (spread + 3.0 * self._agent_radius) / np.tan(np.radians(fovy) / 2.0)
        if self._follow_distance is None:
            self._follow_distance = target
        self._follow_distance += FOLLOW_SMOOTHING * (target - self._follow_distance)
        cam.lookat[:] = centre3
        cam.distance = self._follow_distance

    def _caption(self, frame: np.ndarray, caption: str) -> None:
        """Burn ``caption`` (lines split on newlines) into the top-left corner of frame."""
        if self._font is None:
            size = max(12, self.cfg.height // 32)
            try:
                self._font = ImageFont.load_default(size=size)
            except (TypeError, OSError):  # Pillow < 10.1 or no FreeType
                self._font = ImageFont.load_default()
        draw_probe = ImageDraw.Draw(Image.new("L", (1, 1)))
        left, top, right, bottom = draw_probe.multiline_textbbox((0, 0), caption,
                                                                 font=self._font)
        pad = 6
        h = min(frame.shape[0], bottom + 2 * pad)
        w = min(frame.shape[1], right + 2 * pad)
        # Only the caption's box goes through PIL: dim it, then draw the text on it.
        region = (frame[:h, :w].astype(np.uint16) * 2 // 5).astype(np.uint8)
        image = Image.fromarray(region)
        ImageDraw.Draw(image).multiline_text((pad - left, pad - top), caption,
                                             fill=(255, 255, 255), font=self._font)
        frame[:h, :w] = np.asarray(image)

    def capture(self, data: mujoco.MjData, slots: np.ndarray, centre: np.ndarray,
                caption: str = "", links: Sequence[tuple[int, int]] = ()) -> np.ndarray:
        """Render one frame (:meth:`draw`) and append it to the video; returns it."""
        frame = self.draw(data, slots, centre, caption, links)
        self._write(frame)
        self.frame_times.append(float(data.time))
        return frame

    def draw(self, data: mujoco.MjData, slots: np.ndarray, centre: np.ndarray,
             caption: str = "", links: Sequence[tuple[int, int]] = ()) -> np.ndarray:
        """Render one frame without recording it; returns it, (height, width, 3) uint8.

        Args:
            data: the simulation state. Only ``data.mocap_pos`` of the slot markers is written;
                the position-dependent kinematics (``mj_kinematics``, ``mj_camlight``) are then
                refreshed from the current qpos so the agents are drawn where qpos says (after
                ``mj_step`` they lag one physics step). State (qpos, qvel, act, ctrl, time) and
                the coming physics are untouched.
            slots: (N, d) current slot (reference) positions [units].
            centre: (d,) formation centre [units] (the ``follow`` camera looks at it).
            caption: text burnt into the top-left corner (e.g. mode and time); "" for none.
            links: pairs (i, j) of agents joined by a formation link.
        """
        if self._saved:
            raise RuntimeError("this VideoRecorder has been saved; make a new one")
        scene, model = self.scene, self.model
        if scene.n_agents:
            data.mocap_pos[scene.slot_mocap_ids] = scene.to_world(slots)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        positions = data.xpos[scene.agent_body_ids]  # (N, 3)
        if isinstance(self._camera, mujoco.MjvCamera):
            self._update_follow(scene.to_world(np.asarray(centre, float)), positions)
        self._push_trail(positions)
        self._renderer.update_scene(data, self._camera, self._option)
        self._draw_trails()
        self._draw_links(positions, links)
        frame = self._renderer.render()
        if caption:
            self._caption(frame, caption)
        self.last_frame = frame
        return frame

    # --------------------------------------------------------------------------- encoding
    def _write(self, frame: np.ndarray) -> None:
        if self._writer is None:
            _ensure_ffmpeg()
            self._tmp_dir = tempfile.mkdtemp(prefix="mjformation_video_")
            preset = "medium" if self.scene.quality == "pretty" else "veryfast"
            self._writer = mediapy.VideoWriter(
                Path(self._tmp_dir) / "video.mp4", (self.cfg.height, self.cfg.width),
                fps=float(self.cfg.fps), crf=20, ffmpeg_args=["-preset", preset])
            self._writer.__enter__()
        self._writer.add_image(frame)
        self.n_frames += 1

    def save(self, path: str | os.PathLike[str]) -> int:
        """Finish the MP4 and move it to ``path``; returns the number of frames.

        With no frames captured nothing is written and 0 is returned. The recorder is finished
        afterwards (``capture`` raises); ``n_frames`` keeps the count.
        """
        n = self.n_frames
        self._saved = True
        if self._writer is None:
            return 0
        self._writer.__exit__(None, None, None)
        self._writer = None
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        assert self._tmp_dir is not None
        shutil.move(str(Path(self._tmp_dir) / "video.mp4"), path)
        self._cleanup_tmp()
        return n

    def _cleanup_tmp(self) -> None:
        if self._tmp_dir is not None:
            shutil.rmtree(self._tmp_dir, ignore_errors=True)
            self._tmp_dir = None

    def close(self) -> None:
        """Drop any unsaved video and free the GL context."""
        if self._writer is not None:
            try:
                self._writer.__exit__(None, None, None)
            finally:
                self._writer = None
        self._cleanup_tmp()
        self._renderer.close()

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
