"""Metrics on a hand-computed two-step trajectory."""

import numpy as np
import pytest

from mjformation.core.trajectory import Trajectory
from mjformation.geometry import Sphere
from mjformation.metrics import compute_metrics


def two_step_trajectory():
    # 2 agents in 2-D, 2 control steps of dt = 0.5
    pos = np.array([[[0.0, 0.0], [3.0, 0.0]],
                    [[0.0, 1.0], [3.0, 0.0]],
                    [[0.0, 1.0], [3.0, 2.0]]])
    ref = np.array([[[0.0, 0.0], [3.0, 4.0]],
                    [[0.0, 0.0], [3.0, 0.0]],
                    [[0.0, 1.0], [3.0, 2.0]]])
    u = np.array([[[3.0, 4.0], [0.0, 0.0]],
                  [[0.0, 0.0], [1.0, 0.0]]])
    T, N = 2, 2
    return Trajectory(
        dt=0.5, t=np.array([0.0, 0.5, 1.0]), positions=pos, velocities=np.zeros_like(pos),
        ref_positions=ref, ref_velocities=np.zeros_like(pos), centre=ref.mean(axis=1),
        offsets=np.zeros_like(pos), commands=u, status=np.array(["solved", "fallback"]),
        iterations=np.array([3, 5]), solve_time=np.array([1e-4, 2e-4]),
        slack=np.array([0.0, 0.25]), violation=np.array([0.0, 1e-3]),
        fallback=np.array([False, True]), controller_time=np.array([0.001, 0.003]),
        contacts_agent_obstacle=np.array([0, 4]), contacts_agent_agent=np.array([1, 0]),
        modes=np.array(["", "", ""]), active=np.ones((T + 1, N), bool))


def test_hand_computed_metrics():
    traj = two_step_trajectory()
    ob = Sphere(name="s", center=np.array([0.0, 3.0]), radius=1.0)
    m = compute_metrics(traj, [ob], radius=0.25, scenario="hand", controller="c", plant="linear",
                        wall_time=2.0)
    # formation error: e0 = ||(0,0,0,-4)|| = 4, e1 = ||(0,1,0,0)|| = 1, e2 = 0
    assert m["formation_error"]["mean"] == pytest.approx((4.0 + 1.0) / 2)
    assert m["formation_error"]["final"] == pytest.approx(0.0)
    assert m["formation_error"]["max"] == pytest.approx(4.0)
    # shape error, centroids removed: step 0 errors (0,0),(0,-4) -> (0,2),(0,-2): sqrt(8);
    # step 1 (0,1),(0,0) -> (0,.5),(0,-.5): sqrt(.5); step 2: 0
    assert m["shape_error"]["mean"] == pytest.approx((np.sqrt(8.0) + np.sqrt(0.5)) / 2)
    assert m["shape_error"]["initial"] == pytest.approx(np.sqrt(8.0))
    assert m["shape_error"]["final"] == pytest.approx(0.0)
    # energy: ||(3,4,0,0)|| + ||(0,0,1,0)|| = 5 + 1
    assert m["energy"] == pytest.approx(6.0)
    # thesis distance: ||(0,1,0,0)|| + ||(0,0,0,2)|| = 1 + 2; per agent: [1, 2]
    assert m["distance"] == pytest.approx(3.0)
    assert m["path_length"] == pytest.approx([1.0, 2.0])
    # clearance: agent 0 at (0,1) is 2 from the centre -> surface 1, minus radius 0.25
    assert m["min_obstacle_clearance"] == pytest.approx(0.75)
    # agents: closest at step 0: (0,0)-(3,0) = 3 (sqrt(10), sqrt(10) later); minus 2 r
    assert m["min_agent_distance"] == pytest.approx(3.0 - 0.5)
    assert m["contacts"] == {"agent_obstacle": 1, "agent_agent": 1}
    assert m["solver"]["failures"] == 1 and m["solver"]["fallbacks"] == 1
    assert m["solver"]["max_slack"] == pytest.approx(0.25)
    assert m["controller_time"]["total_s"] == pytest.approx(0.004)
    assert m["controller_time"]["median_s"] == pytest.approx(0.002)
    assert m["real_time_factor"] == pytest.approx(1.0 / 2.0)
    assert m["steps"] == 2


def test_shape_error_ignores_where_the_formation_went():
    """A formation carried off its reference rigidly (H-inf paper drift): the slot-tracking
    error grows, the shape error stays that of the shape."""
    import dataclasses

    traj = two_step_trajectory()
    moved = dataclasses.replace(traj, positions=traj.positions + np.array([5.0, -7.0]))
    a = compute_metrics(traj, [], radius=0.25)
    b = compute_metrics(moved, [], radius=0.25)
    assert b["formation_error"]["mean"] > a["formation_error"]["mean"] + 4.0
    assert b["shape_error"] == pytest.approx(a["shape_error"])


def test_no_obstacles_gives_null_clearance():
    m = compute_metrics(two_step_trajectory(), [], radius=0.25)
    assert m["min_obstacle_clearance"] is None


def test_trajectory_roundtrip(tmp_path):
    traj = two_step_trajectory()
    path = traj.save(tmp_path / "t.npz")
    back = Trajectory.load(path)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_array_equal(back.status, traj.status)
    assert back.dt == traj.dt


def test_moving_obstacle_clearance_follows_the_obstacle():
    traj = two_step_trajectory()
    # a disc of radius 1 starting at (0, 3) moving at (0, -2) units/s: at t = 1 its centre is
    # at (0, 1), exactly where agent 0 is -> signed distance -1, minus radius 0.25 (a static
    # disc there would give +0.75, see test_hand_computed_metrics)
    ob = Sphere(name="s", center=np.array([0.0, 3.0]), radius=1.0, velocity=np.array([0, -2.0]))
    m = compute_metrics(traj, [ob], radius=0.25)
    assert m["min_obstacle_clearance"] == pytest.approx(-1.25)


def _line_run(T=40, dt=0.5, agent_speed=1.0, ref_speed=1.0, stop_at=None, **changes):
    """One agent in 2-D following a reference along x; it stops at step ``stop_at``."""
    t = np.arange(T + 1) * dt
    ref = np.stack([ref_speed * t, np.zeros_like(t)], axis=1)[:, None, :]
    x = agent_speed * t if stop_at is None else np.minimum(t, stop_at * dt) * agent_speed
    pos = np.stack([x, np.zeros_like(t)], axis=1)[:, None, :]
    fields = dict(
        dt=dt, t=t, positions=pos, velocities=np.zeros_like(pos), ref_positions=ref,
        ref_velocities=np.zeros_like(pos), centre=ref[:, 0], offsets=np.zeros_like(pos),
        commands=np.zeros((T, 1, 2)), status=np.full(T, "solved"), iterations=np.zeros(T),
        solve_time=np.zeros(T), slack=np.zeros(T), violation=np.zeros(T),
        fallback=np.zeros(T, bool), controller_time=np.zeros(T),
        contacts_agent_obstacle=np.zeros(T, int), contacts_agent_agent=np.zeros(T, int),
        modes=np.full(T + 1, ""), active=np.ones((T + 1, 1), bool))
    fields.update(changes)
    return Trajectory(**fields)


def test_a_clean_run_is_ok():
    m = compute_metrics(_line_run(), [], 0.5)
    assert m["status"] == "ok" and m["status_flags"] == []


def test_a_formation_stopped_behind_its_reference_is_stalled():
    m = compute_metrics(_line_run(stop_at=10), [], 0.5)
    assert m["status"] == "stalled"
    # a steady offset that keeps moving is not a stall
    steady = _line_run(ref_speed=1.0)
    steady.positions[:, 0, 0] -= 3.0
    assert compute_metrics(steady, [], 0.5)["status"] == "ok"


def test_contacts_penetration_fallbacks_and_failures_are_flagged():
    T = 40
    touched = _line_run(contacts_agent_obstacle=np.r_[np.zeros(T - 1, int), 2])
    assert compute_metrics(touched, [], 0.5)["status"] == "contact"
    inside = compute_metrics(_line_run(), [Sphere(name="s", center=np.array([5.0, 0.0]),
                                                  radius=1.0)], 0.5)
    assert inside["min_obstacle_clearance"] < 0 and inside["status"] == "contact"
    fb = _line_run(fallback=np.r_[np.zeros(T - 1, bool), True])
    assert compute_metrics(fb, [], 0.5)["status"] == "solver-fallback"
    failed = _line_run(stop_at=10, termination="physics_error")
    m = compute_metrics(failed, [], 0.5)
    assert m["status"] == "failed" and m["status_flags"] == ["failed", "stalled"]
