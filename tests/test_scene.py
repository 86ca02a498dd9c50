"""The MJCF scene builder: compilation, index maps, exact ZOH under RK4, contacts."""

from __future__ import annotations

import math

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
from mjformation.scenario.obstacles import from_config
from mjformation.scene import build_scene

AXES = "xyz"


def make_scenario(dim: int = 2, count: int = 3, obstacles: tuple = (), **agent_kw) -> Scenario:
    render_kw = agent_kw.pop("render", {})
    sim_kw = agent_kw.pop("sim", {})
    return Scenario(name="test", source="<test>", sim=SimConfig(**sim_kw),
                    agents=AgentsConfig(count=count, dim=dim, **agent_kw),
                    formation=FormationConfig(), reference=ReferenceConfig(),
                    obstacles=tuple(obstacles), controller="lqr", controller_params={},
                    render=RenderConfig(**render_kw))


def every_kind(dim: int) -> list[ObstacleConfig]:
    """One obstacle of each kind, spread out so none overlaps another."""
    z = (1.0,) if dim == 3 else ()
    return [
        ObstacleConfig(kind="sphere", name="sph", center=(6.0, 0.0) + z, radius=1.0),
        ObstacleConfig(kind="cylinder", name="cyl", center=(0.0, 6.0) + z, radius=1.0),
        ObstacleConfig(kind="box", name="box", center=(-6.0, 0.0) + z,
                       half_sizes=(1.0, 0.5) + ((0.5,) if dim == 3 else ()),
                       euler_deg=(0.0, 0.0, 30.0)),
        ObstacleConfig(kind="capsule", name="cap", center=(0.0, -6.0) + z, radius=0.5,
                       half_length=1.0),
        ObstacleConfig(kind="trench", name="tr", center=(12.0, 12.0) + z,
                       direction=(1.0, 0.0) + ((0.0,) if dim == 3 else ()), gap=3.0,
                       wall_length=6.0, wall_thickness=0.5, height=2.0),
        ObstacleConfig(kind="mesh", name="rock", center=(-12.0, -12.0) + z, file="rock.stl"),
        ObstacleConfig(kind="point", name="pt", center=(-12.0, 12.0) + z, radius=0.0),
        ObstacleConfig(kind="sphere", name="mov", center=(12.0, -12.0) + z, radius=1.0,
                       velocity=(1.0, 0.5) + ((0.0,) if dim == 3 else ())),
    ]


def build(scenario: Scenario, start: np.ndarray | None = None):
    obstacles = [o for c in scenario.obstacles for o in from_config(c, scenario.agents.dim)]
    return build_scene(scenario, obstacles, start), obstacles


@pytest.mark.parametrize("dim", [2, 3])
def test_compiles_with_every_obstacle_kind(dim):
    scenario = make_scenario(dim, obstacles=every_kind(dim))
    scene, obstacles = build(scenario)
    model = scene.model
    names = [o.name for o in obstacles]
    assert "tr_left" in names and "tr_right" in names
    assert scene.obstacle_geom_names == tuple(names)
    for gid, name, j in zip(scene.obstacle_geom_ids, scene.obstacle_geom_names,
                            scene.obstacle_index, strict=True):
        assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid) == name
        assert obstacles[j].name == name
    assert model.nmocap == scenario.agents.count + 1  # slot markers + the moving sphere
    assert scene.camera_names == ("top", "perspective")
    for cam in scene.camera_names:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam) >= 0
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_array_equal(model.opt.gravity, 0.0)
    # the zero-radius point obstacle is only drawn: it must not collide
    pt = scene.obstacle_geom_ids[names.index("pt")]
    assert model.geom_contype[pt] == 0 and model.geom_conaffinity[pt] == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_index_maps_and_qpos_is_world_position(dim):
    n = 4
    rng = np.random.default_rng(0)
    start = rng.uniform(-10, 10, (n, dim))
    scenario = make_scenario(dim, count=n, radius=0.3)
    scene, _ = build(scenario, start)
    model = scene.model
    for i in range(n):
        for k in range(dim):
            name = f"agent{i}_{AXES[k]}"
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            assert model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_SLIDE
            np.testing.assert_array_equal(model.jnt_axis[jid], np.eye(3)[k])
            assert scene.qpos_adr[i, k] == model.jnt_qposadr[jid]
            assert scene.qvel_adr[i, k] == model.jnt_dofadr[jid]
            aid = scene.ctrl_adr[i, k]
            assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, aid) == name
            assert model.actuator_trnid[aid, 0] == jid
        assert model.body_jntnum[scene.agent_body_ids[i]] == dim
        assert model.geom_bodyid[scene.agent_geom_ids[i]] == scene.agent_body_ids[i]
    data = mujoco.MjData(model)  # fresh data starts at qpos0 = the starts
    np.testing.assert_allclose(data.qpos[scene.qpos_adr], start, atol=1e-12)
    for q in (start, rng.uniform(-20, 20, (n, dim))):
        data.qpos[scene.qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        xpos = data.xpos[scene.agent_body_ids]
        np.testing.assert_allclose(xpos[:, :dim], q, atol=1e-12)
        if dim == 2:
            np.testing.assert_allclose(xpos[:, 2], 0.3)


@pytest.mark.parametrize("dim,mass", [(2, 1.0), (3, 2.5)])
def test_zero_order_hold_is_exact_under_rk4(dim, mass):
    """Constant ctrl = m a over one control period: p0 + v0 T + a T^2 / 2, v0 + a T."""
    n = 3
    rng = np.random.default_rng(1)
    start = np.zeros((n, dim))
    start[:, 0] = 10.0 * np.arange(n)  # far apart: no contacts
    scenario = make_scenario(dim, count=n, mass=mass, max_input=4.0,
                             sim=dict(timestep=0.01, control_period=0.1))
    scene, _ = build(scenario, start)
    model = scene.model
    data = mujoco.MjData(model)
    v0 = rng.uniform(-2, 2, (n, dim))
    a = rng.uniform(-4, 4, (n, dim))
    data.qvel[scene.qvel_adr] = v0
    data.ctrl[scene.ctrl_adr] = mass * a
    for _ in range(scenario.sim.substeps):
        mujoco.mj_step(model, data)
    T = scenario.sim.control_period
    assert data.ncon == 0
    np.testing.assert_allclose(data.time, T, atol=1e-12)
    np.testing.assert_allclose(data.qpos[scene.qpos_adr], start + v0 * T + 0.5 * a * T**2,
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(data.qvel[scene.qvel_adr], v0 + a * T, rtol=0, atol=1e-9)
    limit = mass * 4.0
    np.testing.assert_allclose(model.actuator_ctrlrange[scene.ctrl_adr.ravel()],
                               np.tile([-limit, limit], (n * dim, 1)))


def test_single_integrator_velocity_actuator():
    """Velocity actuator force kv (ctrl - qd), with ctrl limited to +- max_input."""
    scenario = make_scenario(2, count=2, dynamics="single_integrator", velocity_gain=30.0,
                             max_input=2.0)
    scene, _ = build(scenario, np.array([[0.0, 0.0], [5.0, 0.0]]))
    model, data = scene.model, mujoco.MjData(scene.model)
    data.qvel[scene.qvel_adr] = [[0.5, -0.2], [0.0, 1.0]]
    data.ctrl[scene.ctrl_adr] = [[1.0, 1.0], [-2.0, 0.5]]
    mujoco.mj_forward(model, data)
    expected = 30.0 * (data.ctrl[scene.ctrl_adr] - data.qvel[scene.qvel_adr])
    np.testing.assert_allclose(data.qfrc_actuator[scene.qvel_adr], expected, atol=1e-12)
    np.testing.assert_allclose(model.actuator_ctrlrange[scene.ctrl_adr.ravel()],
                               np.tile([-2.0, 2.0], (4, 1)))


def _contact_pairs(model, data) -> set[tuple[int, int]]:
    return {tuple(sorted((int(c.geom1), int(c.geom2)))) for c in data.contact[:data.ncon]}


@pytest.mark.parametrize("dim,kind", [(2, "cylinder"), (2, "box"), (3, "sphere"),
                                      (3, "capsule"), (3, "mesh")])
def test_agent_pushed_into_obstacle_makes_a_contact(dim, kind):
    z = (0.0,) if dim == 3 else ()
    cfg = {
        "cylinder": ObstacleConfig(kind="cylinder", name="o", center=(3.0, 0.0), radius=1.0),
        "box": ObstacleConfig(kind="box", name="o", center=(3.0, 0.0), half_sizes=(1.0, 1.0)),
        "sphere": ObstacleConfig(kind="sphere", name="o", center=(3.0, 0.0, 0.0), radius=1.0),
        "capsule": ObstacleConfig(kind="capsule", name="o", center=(3.0, 0.0, 0.0),
                                  radius=0.6, half_length=1.0),
        "mesh": ObstacleConfig(kind="mesh", name="o", center=(3.0, 0.0, 0.0), file="rock.stl"),
    }[kind]
    scenario = make_scenario(dim, count=1, obstacles=(cfg,), radius=0.4,
                             sim=dict(timestep=0.01, control_period=0.1))
    start = np.array([[-2.0, 0.0] + list(z)])
    scene, obstacles = build(scenario, start)
    model, data = scene.model, mujoco.MjData(scene.model)
    push = np.zeros((1, dim))
    push[0, 0] = 2.0  # accelerate towards +x, into the obstacle
    data.ctrl[scene.ctrl_adr] = scenario.agents.mass * push
    pair = tuple(sorted((int(scene.agent_geom_ids[0]), int(scene.obstacle_geom_ids[0]))))
    seen = False
    for _ in range(600):
        mujoco.mj_step(model, data)
        pairs = _contact_pairs(model, data)
        assert pairs <= {pair}  # nothing else (floor, markers) ever touches
        if pair in pairs:
            seen = True
            break
    assert seen, "the agent never touched the obstacle"
    # it touches the surface, it does not pass through it
    p = data.qpos[scene.qpos_adr]
    assert obstacles[0].signed_distance(p)[0] > 0.0


def test_markers_and_floor_never_collide_agents_do():
    scenario = make_scenario(2, count=3, obstacles=(
        ObstacleConfig(kind="cylinder", name="c", center=(0.0, 0.0), radius=1.0),
        ObstacleConfig(kind="cylinder", name="m", center=(5.0, 0.0), radius=1.0,
                       velocity=(1.0, 0.0))), radius=0.5)
    start = np.array([[10.0, 0.0], [10.6, 0.0], [20.0, 0.0]])  # agents 0, 1 overlap
    scene, _ = build(scenario, start)
    model, data = scene.model, mujoco.MjData(scene.model)
    # markers inside the static obstacle, the moving obstacle and agent 2
    data.mocap_pos[scene.slot_mocap_ids] = [[0.0, 0.0, 0.5], [5.0, 0.0, 0.5], [20.0, 0.0, 0.5]]
    mujoco.mj_forward(model, data)
    pairs = _contact_pairs(model, data)
    agents = scene.agent_geom_ids
    assert pairs == {tuple(sorted((int(agents[0]), int(agents[1]))))}
    # the moving obstacle follows pos0 + t v and an agent on its path touches it
    scene.set_moving_obstacles(data, 2.0)
    data.qpos[scene.qpos_adr[2]] = [7.0, 0.0]
    mujoco.mj_forward(model, data)
    gid = scene.obstacle_geom_ids[scene.obstacle_geom_names.index("m")]
    np.testing.assert_allclose(data.geom_xpos[gid][:2], [7.0, 0.0])
    assert tuple(sorted((int(agents[2]), int(gid)))) in _contact_pairs(model, data)


def test_render_settings_follow_the_quality_preset():
    for quality, shadows in (("fast", False), ("pretty", True)):
        scenario = make_scenario(2, render=dict(quality=quality, width=1280, height=720))
        scene, _ = build(scenario)
        model = scene.model
        assert model.vis.global_.offwidth >= 1280 and model.vis.global_.offheight >= 720
        assert bool(model.light_castshadow[0]) is shadows
        floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        assert model.geom_contype[floor] == 0 and model.geom_conaffinity[floor] == 0
        assert bool(model.mat_reflectance[model.geom_matid[floor]] > 0) is shadows
        # markers: translucent, no collisions
        markers = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"slot{i}")
                   for i in range(3)]
        assert np.all(model.geom_contype[markers] == 0)
        assert np.all(model.geom_rgba[markers, 3] < 1)


def test_top_camera_frames_the_extent():
    """Orthographic top camera: centred on the extent, fovy (visible height) covers it."""
    scenario = make_scenario(2, count=2, render=dict(width=640, height=480))
    start = np.array([[0.0, 0.0], [2.0, 0.0]])
    scene, _ = build(scenario, start)
    model = scene.model
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    box = np.array([[-5.0, -3.0], [40.0, 8.0]])
    scene2 = build_scene(scenario, [], start, extent=(box[0], box[1]))
    cam2 = mujoco.mj_name2id(scene2.model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    for sc, c in ((scene, cam), (scene2, cam2)):
        m = sc.model
        assert m.cam_projection[c] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC
        np.testing.assert_allclose(m.cam_pos[c][:2], sc.extent.mean(0))
        height = m.cam_fovy[c]
        size = sc.extent[1] - sc.extent[0]
        assert height >= size[1] - 1e-9 and height * 640 / 480 >= size[0] - 1e-9
        np.testing.assert_allclose(m.cam_mat0[c].reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-12)
    assert np.all(scene2.extent[0] <= box[0]) and np.all(scene2.extent[1] >= box[1])


def test_floor_square_and_height_for_the_video():
    """The floor checker square is a 1-2-5 length sized to the team; floor_z is the plane's."""
    for dim in (2, 3):
        sc = Scenario(name="floor", source="<test>", sim=SimConfig(),
                      agents=AgentsConfig(count=3, dim=dim, radius=0.5),
                      formation=FormationConfig(), reference=ReferenceConfig(), obstacles=(),
                      controller="lqr", controller_params={}, render=RenderConfig())
        start = np.zeros((3, dim))
        start[:, 0] = [0.0, 4.0, 8.0]
        scene = build_scene(sc, [], start)
        mantissa = scene.floor_tile / 10.0 ** math.floor(math.log10(scene.floor_tile))
        assert min(abs(mantissa - m) for m in (1.0, 2.0, 5.0)) < 1e-9
        assert 0.5 <= scene.floor_tile <= 5.0
        floor = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        assert scene.floor_z == pytest.approx(scene.model.geom_pos[floor, 2])
