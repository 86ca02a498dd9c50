"""Off-screen video frames, MP4 encoding, the GL backend check, and the run plots."""

from __future__ import annotations

import dataclasses
import types

import mujoco
import numpy as np
import pytest

from mjformation.core.config import (
    AgentsConfig,
    FormationConfig,
    ObstacleConfig,
    ReferenceConfig,
    RenderConfig,
    Scenario,
    SimConfig,
)
from mjformation.core.errors import RenderError
from mjformation.render.gl import active_backend, check_gl, render_error
from mjformation.render.plots import (
    cumulative_distance,
    cumulative_energy,
    formation_error,
    plot_run,
)
from mjformation.scenario.obstacles import from_config
from mjformation.scene import build_scene
from mjformation.scene.palette import agent_colors

W, H = 160, 120


def make_scene(camera: str = "top", quality: str = "fast", trail: int = 5, dim: int = 2):
    z = (0.0,) if dim == 3 else ()
    obstacles_cfg = (ObstacleConfig(kind="cylinder", name="c", center=(4.0, 3.0) + z,
                                    radius=1.0),)
    scenario = Scenario(
        name="render", source="<test>", sim=SimConfig(),
        agents=AgentsConfig(count=3, dim=dim, radius=0.6), formation=FormationConfig(),
        reference=ReferenceConfig(), obstacles=obstacles_cfg, controller="lqr",
        controller_params={},
        render=RenderConfig(camera=camera, quality=quality, width=W, height=H, fps=10,
                            trail=trail))
    obstacles = [o for c in obstacles_cfg for o in from_config(c, dim)]
    start = np.array([[0.0, 0.0], [3.0, -2.0], [6.0, 0.0]])
    if dim == 3:
        start = np.column_stack([start, np.ones(3)])
    scene = build_scene(scenario, obstacles, start)
    return scenario, scene, start


def recorder(scenario, scene, **kwargs):
    from mjformation.render.video import VideoRecorder

    return VideoRecorder(scene.model, scene, scenario.render, dt_frame=0.1, **kwargs)


@pytest.mark.render
def test_top_frame_shows_each_agent_in_its_colour():
    scenario, scene, start = make_scene()
    data = mujoco.MjData(scene.model)
    with recorder(scenario, scene, framing="scene") as rec:
        frame = rec.capture(data, start + 0.3, start.mean(0))
    assert frame.shape == (H, W, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 20
    # the scene's orthographic top camera: world (x, y) -> pixel through the fitted extent
    model = scene.model
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    height_units = model.cam_fovy[cam]
    centre = model.cam_pos[cam][:2]
    px = W / 2 + (start[:, 0] - centre[0]) / (height_units * W / H) * W
    py = H / 2 - (start[:, 1] - centre[1]) / height_units * H
    palette = agent_colors(3)[:, :3]
    for i in range(3):
        rgb = frame[int(round(py[i])), int(round(px[i]))].astype(float)
        direction = rgb / np.linalg.norm(rgb)
        scores = palette @ direction / np.linalg.norm(palette, axis=1)
        assert np.argmax(scores) == i, (i, rgb)


@pytest.mark.render
def test_capture_touches_only_marker_mocap_and_overlays_change_the_image():
    scenario, scene, start = make_scene(trail=4)
    model = scene.model
    data = mujoco.MjData(model)
    data.qvel[scene.qvel_adr] = 0.5
    data.ctrl[scene.ctrl_adr] = 1.0
    mujoco.mj_step(model, data)
    before = {k: getattr(data, k).copy() for k in ("qpos", "qvel", "ctrl", "act")}
    t0 = data.time
    slots = start + np.array([0.5, 0.0])
    with recorder(scenario, scene) as rec:
        plain = rec.capture(data, slots, slots.mean(0))
        captioned = rec.capture(data, slots, slots.mean(0), caption="mode A\nt = 0.01 s",
                                links=[(0, 1), (1, 2)])
        assert rec.n_frames == 2
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(data, k), v)
    assert data.time == t0
    np.testing.assert_allclose(data.mocap_pos[scene.slot_mocap_ids], scene.to_world(slots))
    corner = (slice(0, 12), slice(0, 40))
    assert np.abs(captioned[corner].astype(int) - plain[corner]).mean() > 10  # the caption
    assert np.any(captioned != plain)


@pytest.mark.render
@pytest.mark.parametrize("camera,quality,dim", [("follow", "fast", 2),
                                                ("perspective", "pretty", 3)])
def test_other_cameras_and_presets_render(camera, quality, dim):
    scenario, scene, start = make_scene(camera, quality, dim=dim)
    data = mujoco.MjData(scene.model)
    with recorder(scenario, scene) as rec:
        for k in range(3):
            data.qpos[scene.qpos_adr] = start + 0.2 * k
            frame = rec.capture(data, start, start.mean(0), caption=f"t = {k}")
    assert frame.shape == (H, W, 3) and frame.std() > 5.0


@pytest.mark.render
def test_save_mp4_and_read_back(tmp_path):
    """Read back with imageio-ffmpeg: mediapy 1.2.7's reader passes ``-vsync``, which the
    bundled ffmpeg 9 no longer accepts (google/mediapy PR #88); its writer is fine."""
    import imageio_ffmpeg

    scenario, scene, start = make_scene()
    data = mujoco.MjData(scene.model)
    rec = recorder(scenario, scene)
    assert rec.save(tmp_path / "empty.mp4") == 0 and not (tmp_path / "empty.mp4").exists()
    rec = recorder(scenario, scene)
    t, frames = 0.0, 0
    while t < 0.75:  # frames every dt_frame = 0.1 s of simulated time
        if rec.due(t):
            rec.capture(data, start, start.mean(0), caption=f"t = {t:.2f}")
            frames += 1
        t = round(t + 0.05, 10)
    assert frames == 8 and rec.n_frames == 8
    path = tmp_path / "sub" / "video.mp4"
    assert rec.save(path) == 8
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert tuple(meta["size"]) == (W, H) and meta["fps"] == pytest.approx(10.0)
    video = np.stack([np.frombuffer(f, np.uint8).reshape(H, W, 3) for f in reader])
    assert video.shape == (8, H, W, 3)
    assert np.abs(video[-1].astype(int) - rec.last_frame).mean() < 8.0  # lossy but close
    with pytest.raises(RuntimeError):
        rec.capture(data, start, start.mean(0))
    rec.close()


@pytest.mark.render
def test_gl_check_and_error_message():
    assert check_gl() == active_backend()
    err = render_error("egl", "GLError: boom")
    assert isinstance(err, RenderError)
    text = str(err)
    for needle in ("MUJOCO_GL=egl (this process): GLError: boom", "osmesa", "libegl1",
                   "libosmesa6"):
        assert needle in text


# ------------------------------------------------------------------------------- plots
def synthetic_traj(dim: int = 2, T: int = 40, N: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = 0.1 * np.arange(T + 1)
    centre = np.zeros((T + 1, dim))
    centre[:, 0] = t
    ref = centre[:, None, :] + rng.normal(size=(1, N, dim))
    pos = ref + 0.1 * rng.normal(size=(T + 1, N, dim))
    vel = np.gradient(pos, 0.1, axis=0)
    return types.SimpleNamespace(t=t, positions=pos, velocities=vel, ref_positions=ref,
                                 centre=centre, commands=rng.normal(size=(T, N, dim)))


def test_metric_curves_match_their_definitions():
    traj = synthetic_traj()
    T = len(traj.t) - 1
    e = formation_error(traj)
    k = 7
    assert e[k] == pytest.approx(np.linalg.norm((traj.positions[k]
                                                 - traj.ref_positions[k]).ravel()))
    energy = cumulative_energy(traj)
    assert energy[0] == 0.0 and len(energy) == T + 1
    assert energy[-1] == pytest.approx(sum(np.linalg.norm(u.ravel()) for u in traj.commands))
    stacked, per_agent = cumulative_distance(traj)
    steps = np.diff(traj.positions, axis=0)
    assert stacked[-1] == pytest.approx(sum(np.linalg.norm(s.ravel()) for s in steps))
    assert per_agent[-1] == pytest.approx(np.linalg.norm(steps, axis=2).sum())
    assert np.all(per_agent >= stacked - 1e-12)  # triangle inequality


@pytest.mark.parametrize("dim", [2, 3])
def test_plot_run_writes_both_pngs(tmp_path, dim):
    import matplotlib.image

    z = (0.0,) if dim == 3 else ()
    cfgs = [ObstacleConfig(kind="sphere", name="s", center=(2.0, 1.0) + z, radius=0.5,
                           margin=0.2),
            ObstacleConfig(kind="box", name="b", center=(3.0, -1.0) + z,
                           half_sizes=(0.5, 0.3) + ((0.4,) if dim == 3 else ()),
                           euler_deg=(0.0, 0.0, 20.0), margin=0.1),
            ObstacleConfig(kind="point", name="p", center=(1.0, 2.0) + z, radius=0.0,
                           margin=0.5),
            ObstacleConfig(kind="cylinder", name="m", center=(0.0, -2.0) + z, radius=0.4,
                           velocity=(0.1, 0.0) + ((0.0,) if dim == 3 else ()))]
    obstacles = [o for c in cfgs for o in from_config(c, dim)]
    paths = plot_run(synthetic_traj(dim), obstacles, tmp_path / "plots", "test")
    assert [p.name for p in paths] == ["top_view.png", "metrics.png"]
    for p in paths:
        img = matplotlib.image.imread(p)
        assert img.shape[0] > 300 and img.shape[1] > 300 and img.std() > 0.05


def test_formation_links_follow_the_slot_geometry():
    from mjformation.render.overlays import formation_links

    angles = 2 * np.pi * np.arange(5) / 5
    circle = np.column_stack([np.cos(angles), np.sin(angles)])
    assert sorted(formation_links(circle)) == [(0, 1), (0, 4), (1, 2), (2, 3), (3, 4)]
    grid = np.array([[x, y] for y in range(3) for x in range(3)], float)  # 3 x 3, row-major
    links = formation_links(grid)
    assert len(links) == 12 and (0, 1) in links and (0, 3) in links and (0, 4) not in links
    line = np.column_stack([np.arange(4.0), np.zeros(4)])
    assert formation_links(line) == [(0, 1), (1, 2), (2, 3)]
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    assert len(formation_links(cube)) == 12
    dup = np.vstack([line, line[:1]])  # a fifth slot on top of the first
    assert formation_links(dup) == [(0, 1), (1, 2), (2, 3)]
    assert formation_links(np.zeros((1, 2))) == []


def test_nice_length():
    from mjformation.render.overlays import nice_length

    assert [nice_length(x) for x in (0.37, 1.0, 3.9, 7.2, 140.0)] == [0.2, 1.0, 2.0, 5.0,
                                                                        100.0]


@pytest.mark.render
def test_action_framing_fits_the_team_with_a_minimum_agent_size():
    from mjformation.render.framing import MIN_AGENT_PX

    scenario, scene, start = make_scene(trail=0)
    data = mujoco.MjData(scene.model)
    with recorder(scenario, scene) as rec:  # default framing: the action
        frame = rec.capture(data, start, start.mean(0))
        lookat, height = rec.view
    radius = 0.6
    assert H * 2 * radius / height >= MIN_AGENT_PX - 1e-9  # agents at least that many px
    px = W / 2 + (start[:, 0] - lookat[0]) / height * H
    py = H / 2 - (start[:, 1] - lookat[1]) / height * H
    assert np.all((px > 0) & (px < W) & (py > 0) & (py < H))
    palette = agent_colors(3)[:, :3]
    for i in range(3):
        rgb = frame[int(round(py[i])), int(round(px[i]))].astype(float)
        scores = palette @ (rgb / np.linalg.norm(rgb)) / np.linalg.norm(palette, axis=1)
        assert np.argmax(scores) == i, (i, rgb)


@pytest.mark.render
def test_reference_path_centre_legend_and_scale_bar_are_drawn():
    scenario, scene, start = make_scene(trail=0)
    big = dataclasses.replace(scenario.render, width=640, height=480)
    scenario = dataclasses.replace(scenario, render=big)
    scene = build_scene(scenario, [o for c in scenario.obstacles
                                   for o in from_config(c, 2)], start)
    data = mujoco.MjData(scene.model)
    path = np.column_stack([np.linspace(-2.0, 8.0, 50), np.full(50, -1.0)])
    frames = {}
    for key, kwargs in {"plain": dict(legend=False, scale_bar=False),
                        "path": dict(legend=False, scale_bar=False, reference_path=path),
                        "all": dict(reference_path=path)}.items():
        with recorder(scenario, scene, **kwargs) as rec:
            frames[key] = rec.draw(data, start, start.mean(0)).astype(int)
            ngeom = rec._renderer.scene.ngeom
        frames[key + "_ngeom"] = ngeom
    assert frames["path_ngeom"] > frames["plain_ngeom"]  # the dashes
    assert np.any(frames["path"] != frames["plain"])
    corner_l = (slice(480 - 60, 480), slice(0, 100))
    corner_r = (slice(480 - 40, 480), slice(640 - 100, 640))
    assert np.abs(frames["all"][corner_l] - frames["path"][corner_l]).mean() > 10  # legend
    assert np.abs(frames["all"][corner_r] - frames["path"][corner_r]).mean() > 3  # scale bar
    with pytest.raises(ValueError):
        recorder(scenario, scene, reference_path=np.zeros((4, 3)))


@pytest.mark.render
def test_3d_views_get_drop_lines_and_shadows():
    scenario, scene, start = make_scene("perspective", dim=3, trail=0)
    data = mujoco.MjData(scene.model)
    with recorder(scenario, scene) as rec:
        rec.draw(data, start, start.mean(0))
        n3 = rec._renderer.scene.ngeom
    scenario2, scene2, start2 = make_scene("perspective", dim=2, trail=0)
    with recorder(scenario2, scene2) as rec:
        rec.draw(mujoco.MjData(scene2.model), start2, start2.mean(0))
        n2 = rec._renderer.scene.ngeom
    # 3 drop lines + 3 agent shadows + 1 obstacle shadow + the centre cross's z arm
    assert n3 - scene.model.ngeom == n2 - scene2.model.ngeom + 8


def test_metrics_plot_marks_mode_switches_and_3d_top_view_has_a_side_view(tmp_path):
    import matplotlib.image

    from mjformation.render.plots import mode_switches, plot_metrics, plot_top_view

    traj = synthetic_traj(3)
    T = len(traj.t) - 1
    traj.modes = np.array(["a"] * 10 + ["b"] * 10 + ["a"] * (T + 1 - 20))
    assert mode_switches(traj) == [(traj.t[10], "b"), (traj.t[20], "a")]
    plot_metrics(traj, tmp_path / "m.png")
    top3 = matplotlib.image.imread(plot_top_view(traj, [], tmp_path / "t3.png"))
    top2 = matplotlib.image.imread(plot_top_view(synthetic_traj(2), [], tmp_path / "t2.png"))
    assert top3.shape[0] > 1.3 * top2.shape[0]  # the side view below the top view
