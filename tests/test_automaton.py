"""The hybrid automaton (eq. 1) and its supervisor: parsing and determinism, guards (time,
after, region, sense, gap, clear), dwell-time deferral, smooth slot blending, split / unite,
dismiss, and the six events of the paper's Fig. 1 in order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mjformation.core.config import FormationConfig
from mjformation.core.errors import ScenarioError
from mjformation.core.types import RefSample
from mjformation.formation.automaton import shape_links
from mjformation.formation.guards import across, free_gap
from mjformation.formation.reference import make_reference
from mjformation.formation.shapes import offsets
from mjformation.formation.supervisor import Supervisor, smoothstep5
from mjformation.geometry import Sphere, trench_walls
from mjformation.scenario.automaton import build_supervisor, check_obstacle_names, parse_automaton
from mjformation.scenario.initial import initial_state
from mjformation.scenario.load import load_scenario
from mjformation.scenario.obstacles import obstacles_from_configs

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SQUARE = offsets(FormationConfig(shape="square", spacing=1.0), 4, 2)


def _base(t: float, offs: np.ndarray = SQUARE, v=(0.5, 0.0)) -> RefSample:
    v = np.asarray(v, float)
    n, d = offs.shape
    c = v * t
    return RefSample(c + offs, np.tile(v, (n, 1)), np.zeros((n, d)), c, v, offs)


def _run(sup: Supervisor, steps: int, dt: float, obstacles=(), offs=SQUARE, v=(0.5, 0.0),
         x0=None):
    """Kinematic loop: agents sit on the previous step's slots (perfect tracking)."""
    x = (offs.copy() if x0 is None else np.array(x0, float))
    outs = []
    for k in range(steps):
        out = sup.update(k, k * dt, x, np.zeros_like(x), obstacles, _base(k * dt, offs, v))
        outs.append(out)
        x = out.reference.positions
    return outs


def _trench_raw(**extra):
    raw = {"initial": "square", "dwell": 1.0, "transition_time": 1.5,
           "vertices": {"square": {}, "line": {"shape": "line", "spacing": 0.6, "axis": [1, 0],
                                               "assignment": "nearest"}},
           "edges": [{"from": "square", "label": "transform 1", "to": "line",
                      "guard": {"gap": {"lookahead": 3.0, "clearance": 0.3,
                                        "obstacle": "trench"}}},
                     {"from": "line", "label": "transform 2", "to": "square",
                      "guard": {"clear": {"obstacle": "trench", "delta": 0.5, "passed": True}}}]}
    raw.update(extra)
    return raw


# ----------------------------------------------------------------------------- parsing
def test_parse_builds_vertices_edges_and_labels():
    a = parse_automaton(_trench_raw(), 4, 2, "f.yaml")
    assert a.initial == "square" and set(a.vertices) == {"square", "line"}
    assert a.vertices["square"].kind == "base" and a.vertices["line"].kind == "shape"
    assert a.labels == ("transform 1", "transform 2")
    assert [e.label for e in a.outgoing("line")] == ["transform 2"]
    line = a.vertices["line"].groups[0]
    np.testing.assert_allclose(line.slots[:, 0], [-0.9, -0.3, 0.3, 0.9])
    assert line.links == ((0, 1), (1, 2), (2, 3))


@pytest.mark.parametrize("mutate, key, text", [
    (lambda r: r["edges"].append({"from": "square", "label": "transform 1", "to": "square"}),
     "automaton.edges.2.label", "deterministic"),
    (lambda r: r.update(initial="nowhere"), "automaton.initial", "one of the vertices"),
    (lambda r: r["edges"][0].update(to="circle"), "automaton.edges.0.to", "unknown vertex"),
    (lambda r: r["edges"][0].update(guard={"smell": 1}), "automaton.edges.0.guard.smell",
     "unknown guard"),
    (lambda r: r["edges"][0]["guard"]["gap"].pop("lookahead"),
     "automaton.edges.0.guard.gap.lookahead", "lookahead"),
    (lambda r: r["vertices"]["line"].update(spacing=-1.0), "automaton.vertices.line.spacing",
     "positive"),
    (lambda r: r["vertices"]["line"].update(shape="blob"), "automaton.vertices.line.shape",
     "must be one of"),
    (lambda r: r["vertices"]["line"].update(colour="red"), "automaton.vertices.line.colour",
     "unknown key"),
    (lambda r: r.update(dwell=-1), "automaton.dwell", ">= 0"),
    (lambda r: r["vertices"]["square"].update(assignment="nearest"),
     "automaton.vertices.square.shape", "give the vertex's shape"),
    (lambda r: r.update(events=["transform 1"]), "automaton.edges.1.label", "not in"),
    (lambda r: r["vertices"].update(pair={"groups": [{"agents": [0, 1], "shape": "line"},
                                                      {"agents": [1, 2, 3]}]}),
     "automaton.vertices.pair.groups.1.agents", "already in group 0"),
    (lambda r: r["vertices"].update(pair={"groups": [{"agents": [0, 1]}, {"agents": [2]}]}),
     "automaton.vertices.pair.groups", "partition"),
    (lambda r: r["vertices"].update(pair={"groups": [{"agents": [0, 1, 2, 9]}]}),
     "automaton.vertices.pair.groups.0.agents", "out of range"),
    (lambda r: r["edges"][0].update(guard={"region": {"box": {"low": [0, 0]}}}),
     "automaton.edges.0.guard.region.box", "low and high"),
    (lambda r: r["edges"][0].update(guard={"time": 1, "after": 2}), "automaton.edges.0.guard",
     "exactly one"),
    (lambda r: r["vertices"].update(pair={"groups": [
        {"agents": [0, 1], "reference": {"kind": "spiral"}}, {"agents": [2, 3]}]}),
     "automaton.vertices.pair.groups.0.reference.kind", "unknown reference kind"),
    (lambda r: r["vertices"].update(pair={"groups": [
        {"agents": [0, 1], "reference": {"kind": "straight", "speed": 2}}, {"agents": [2, 3]}]}),
     "automaton.vertices.pair.groups.0.reference.speed", "unknown key"),
    (lambda r: r["vertices"].update(pair={"groups": [
        {"agents": [0, 1], "reference": {"velocity": [1, 0]}}, {"agents": [2, 3]}]}),
     "automaton.vertices.pair.groups.0.reference.kind", "needs a kind"),
    (lambda r: r["vertices"].update(pair={"groups": [
        {"agents": [0, 1], "reference": {"kind": "waypoints", "points": [[0, 0]]}},
        {"agents": [2, 3]}]}),
     "automaton.vertices.pair.groups.0.reference.points", "at least 2 points"),
])
def test_parse_errors_name_the_key_path(mutate, key, text):
    raw = _trench_raw()
    mutate(raw)
    with pytest.raises(ScenarioError) as exc:
        parse_automaton(raw, 4, 2, "f.yaml")
    assert exc.value.key == key and text in str(exc.value) and exc.value.file == "f.yaml"


def test_guard_obstacle_names_are_checked_against_the_scene():
    a = parse_automaton(_trench_raw(), 4, 2, "f.yaml")
    walls = trench_walls("trench", [8.0, 0.0], [1.0, 0.0], 0.8, 4.0, 0.3)
    check_obstacle_names(a, walls)  # trench matches trench_left / trench_right
    with pytest.raises(ScenarioError) as exc:
        check_obstacle_names(a, [Sphere("rock", [0.0, 0.0], 1.0)])
    assert exc.value.key == "automaton.edges.0.guard.gap.obstacle"


def test_loader_validates_the_automaton_section():
    with pytest.raises(ScenarioError) as exc:
        load_scenario(SCENES / "hinf_example3.yaml",
                      ["automaton.edges.1.from=square", "automaton.edges.1.label=transform 1"])
    assert exc.value.key == "automaton.edges.1.label"
    sc = load_scenario(SCENES / "hinf_fig1.yaml")
    sup = build_supervisor(sc, obstacles_from_configs(sc.obstacles, 2), 0.004)
    assert sup.mode == "scattered"


# ----------------------------------------------------------------------------- guards
def test_free_gap_of_a_trench_and_the_normal():
    walls = trench_walls("t", [5.0, 0.0], [1.0, 0.0], 0.8, 4.0, 0.3)
    gap, ahead = free_gap(walls, np.zeros(2), np.array([1.0, 0.0]), 6.0, 5.0, samples=25)
    assert gap == pytest.approx(0.8, abs=2e-3) and 3.0 <= ahead <= 6.0
    gap, _ = free_gap(walls, np.zeros(2), np.array([1.0, 0.0]), 2.0, 5.0)
    assert gap == np.inf  # the trench is beyond the lookahead
    np.testing.assert_allclose(across(np.array([1.0, 0.0])), [0.0, 1.0])
    np.testing.assert_allclose(across(np.array([0.0, 1.0, 0.0])), [-1.0, 0.0, 0.0])


def test_trench_events_are_sensed_not_timed():
    walls = trench_walls("trench", [8.0, 0.0], [1.0, 0.0], 0.8, 4.0, 0.3)
    sup = Supervisor(parse_automaton(_trench_raw(), 4, 2, "f"))
    dt = 0.1
    outs = _run(sup, 400, dt, walls)
    ev = [e for e in sup.events if not e["deferred"]]
    assert [e["label"] for e in ev] == ["transform 1", "transform 2"]
    t1, t2 = ev[0]["t"], ev[1]["t"]
    # fired when the trench (x in [6, 10]) is within the 3-unit lookahead of the centre ...
    assert 2.9 <= 0.5 * t1 <= 3.1 and "gap 0.8" in ev[0]["guard"]
    # ... and restored once every agent is past x = 10 by more than delta = 0.5
    k2 = int(round(t2 / dt))
    x_at = outs[k2 - 1].reference.positions
    assert np.all(x_at[:, 0] > 10.0)
    modes = [o.mode for o in outs]
    assert modes[int(t1 / dt) + 1] == "line"
    # the line is inside the gap while in the trench: all agents within |y| < 0.4 - radius
    inside = [o.reference.positions for o in outs if 6.0 < o.reference.centre[0] < 10.0]
    assert np.abs(np.array(inside)[..., 1]).max() < 1e-9


def test_time_region_sense_after_and_combinators():
    raw = {"initial": "a", "vertices": {"a": {}, "b": {}, "c": {}, "d": {}, "e": {}},
           "edges": [
               {"from": "a", "label": "go", "to": "b", "guard": {"time": 1.0}},
               {"from": "b", "label": "go", "to": "c",
                "guard": {"region": {"ball": {"center": [1.5, 0.0], "radius": 0.2}}}},
               {"from": "c", "label": "go", "to": "d",
                "guard": {"all": [{"sense": {"obstacle": "rock", "delta": 1.0}},
                                  {"after": 0.5}]}},
               {"from": "d", "label": "go", "to": "e",
                "guard": {"any": [{"time": 100.0}, {"region": {"of": "all", "box": {
                    "low": [3.0, -9.0], "high": [9.0, 9.0]}}}]}}]}
    rock = Sphere("rock", [4.0, 2.2], 1.0)
    sup = Supervisor(parse_automaton(raw, 4, 2, "f"))
    _run(sup, 200, 0.05, [rock])
    ts = {e["to"]: e["t"] for e in sup.events}
    assert ts["b"] == pytest.approx(1.0)
    # the agents' centre reaches x = 1.3 (the agents lag the slots by one step)
    assert ts["c"] == pytest.approx(2.65, abs=0.03)
    # the square's corner (c + (0.5, 0.5)) within 1 of the rock's surface: |p - (4, 3)| < 2
    tc = ts["d"]
    corner = np.array([0.5 * tc + 0.5, 0.5])
    assert np.linalg.norm(corner - rock.center) < 2.0 and tc >= ts["c"] + 0.5
    assert ts["e"] == pytest.approx(7.0, abs=0.06)  # all agents past x = 3: c_x - 0.5 >= 3


def test_dwell_defers_an_early_event_and_logs_it():
    raw = {"initial": "a", "dwell": 2.0, "vertices": {"a": {}, "b": {"shape": "line"}},
           "edges": [{"from": "a", "label": "go", "to": "b", "guard": {"time": 0.5}}]}
    sup = Supervisor(parse_automaton(raw, 4, 2, "f"))
    outs = _run(sup, 60, 0.1)
    assert [(e["deferred"], round(e["t"], 6)) for e in sup.events] == [(True, 0.5), (False, 2.0)]
    assert sup.events[1]["guard_t"] == pytest.approx(0.5)
    assert set(sup.events[0]) >= {"step", "t", "label", "from", "to", "guard", "deferred"}
    assert outs[19].mode == "a" and outs[20].mode == "b"


def test_slots_blend_smoothly_and_consistently():
    raw = {"initial": "sq", "transition_time": 2.0,
           "vertices": {"sq": {}, "ln": {"shape": "line", "spacing": 1.0, "axis": [0, 1]}},
           "edges": [{"from": "sq", "label": "go", "to": "ln", "guard": {"time": 1.0}}]}
    sup = Supervisor(parse_automaton(raw, 4, 2, "f"))
    dt = 0.01
    outs = _run(sup, 400, dt)
    P = np.array([o.reference.positions for o in outs])
    V = np.array([o.reference.velocities for o in outs])
    A = np.array([o.reference.accelerations for o in outs])
    # velocities and accelerations are the derivatives of the positions (central differences)
    np.testing.assert_allclose((P[2:] - P[:-2]) / (2 * dt), V[1:-1], atol=2e-3)
    np.testing.assert_allclose((V[2:] - V[:-2]) / (2 * dt), A[1:-1], atol=5e-2)
    # continuous: no jump larger than the motion of one step
    assert np.abs(np.diff(P, axis=0)).max() < 0.02
    np.testing.assert_allclose(outs[-1].reference.offsets[:, 1], [-1.5, -0.5, 0.5, 1.5])
    s, ds, dds = smoothstep5(0.5)
    assert (s, ds) == (0.5, 1.875) and dds == 0.0
    assert smoothstep5(0.0) == (0.0, 0.0, 0.0) and smoothstep5(1.0) == (1.0, 0.0, 0.0)


def test_nearest_assignment_avoids_crossing_paths():
    """With ``assignment: nearest`` the straight blend paths keep the agents apart."""
    raw = {"initial": "sq", "transition_time": 2.0,
           "vertices": {"sq": {}, "ln": {"shape": "line", "spacing": 0.8, "axis": [1, 0],
                                         "assignment": "nearest"}},
           "edges": [{"from": "sq", "label": "go", "to": "ln", "guard": {"time": 0.0}}]}
    sup = Supervisor(parse_automaton(raw, 4, 2, "f"))
    outs = _run(sup, 300, 0.01, v=(0.0, 0.0))
    P = np.array([o.reference.positions for o in outs])
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=-1)
    d[:, range(4), range(4)] = np.inf
    assert d.min() > 0.5
    # the links follow the assignment: consecutive along the line
    x = outs[-1].reference.positions[:, 0]
    order = np.argsort(x)
    expect = sorted((min(a, b), max(a, b)) for a, b in zip(order[:-1], order[1:], strict=True))
    assert sorted(sup.links("ln")) == expect


def test_split_unite_and_dismiss():
    raw = {"initial": "one", "transition_time": 0.5,
           "vertices": {
               "one": {"shape": "square", "spacing": 1.0},
               "two": {"groups": [
                   {"agents": [0, 3], "shape": "line", "spacing": 1.0, "center_offset": [0, 2]},
                   {"agents": [1, 2], "shape": "line", "spacing": 1.0,
                    "center_offset": [0, -2]}]},
               "off": {"shape": "none"}},
           "edges": [{"from": "one", "label": "dismiss", "to": "off", "guard": {"time": 4.0}},
                     {"from": "one", "label": "split", "to": "two", "guard": {"after": 1.0}},
                     {"from": "two", "label": "unite", "to": "one", "guard": {"after": 2.0}}]}
    sup = Supervisor(parse_automaton(raw, 4, 2, "f"))
    outs = _run(sup, 80, 0.1, v=(0.0, 0.0))
    split = outs[25]
    assert split.mode == "two"
    M = split.neighbours
    assert M[0, 3] == 1 and M[1, 2] == 1 and M[0, 1] == 0 and M[3, 2] == 0
    np.testing.assert_allclose(split.reference.offsets[[0, 3], 1], 2.0)
    np.testing.assert_allclose(split.reference.offsets[[1, 2], 1], -2.0)
    assert sorted(sup.links("two")) == [(0, 3), (1, 2)]
    united = outs[38]
    assert united.mode == "one" and united.neighbours is None
    np.testing.assert_allclose(united.reference.offsets, SQUARE)
    off = outs[-1]
    assert off.mode == "off" and not off.active.any() and sup.links("off") == []
    assert outs[10].active.all()


def test_split_groups_follow_their_own_references_and_rejoin():
    """A split with per-group paths: group A goes straight from where its slots were at the
    switch (relative path), group B along absolute waypoints; the common reference keeps
    moving; the unite blends both back onto it."""
    T = 1.0  # transition_time [s]
    raw = {"initial": "one", "transition_time": T,
           "vertices": {
               "one": {"shape": "square", "spacing": 1.0},
               "two": {"groups": [
                   {"agents": [0, 3], "shape": "line", "spacing": 1.0, "center_offset": [0, 2],
                    "reference": {"kind": "straight", "velocity": [0.0, 1.0]}},
                   {"agents": [1, 2], "shape": "line", "spacing": 1.0,
                    "reference": {"kind": "waypoints", "points": [[5, -3], [5, -7]],
                                  "speed": 0.8}}]},
               "three": {"shape": "square", "spacing": 1.0}},
           "edges": [{"from": "one", "label": "split", "to": "two", "guard": {"time": 1.0}},
                     {"from": "two", "label": "unite", "to": "three", "guard": {"after": 3.0}}]}
    auto = parse_automaton(raw, 4, 2, "f")
    assert auto.vertices["two"].groups[0].path.relative
    assert not auto.vertices["two"].groups[1].path.relative
    sup = Supervisor(auto)
    dt, v = 0.01, np.array([0.5, 0.0])
    outs = _run(sup, 600, dt, v=tuple(v))
    t_split = next(e["t"] for e in sup.events if e["label"] == "split")
    t_unite = next(e["t"] for e in sup.events if e["label"] == "unite")
    assert t_split == pytest.approx(1.0) and t_unite == pytest.approx(4.0)
    k0 = round(t_split / dt)
    start_a = v * t_split + np.array([0.0, 2.0])  # common centre + R center_offset
    for k in range(k0 + round(T / dt) + 1, round(t_unite / dt)):  # after the blend
        tau = k * dt - t_split
        ref = outs[k].reference
        assert outs[k].mode == "two"
        np.testing.assert_allclose(ref.positions[[0, 3]].mean(0),
                                   start_a + np.array([0.0, tau]), atol=1e-12)
        wp = np.array([5.0, -3.0 - min(0.8 * tau, 4.0)])
        np.testing.assert_allclose(ref.positions[[1, 2]].mean(0), wp, atol=1e-12)
        np.testing.assert_allclose(ref.velocities[[0, 3]], [[0.0, 1.0]] * 2, atol=1e-12)
        # the line shape rides on the group's own centre (axis x, spacing 1)
        np.testing.assert_allclose(abs(ref.positions[0, 0] - ref.positions[3, 0]), 1.0)
    # velocities are the time derivative of the slots, blends included (central differences
    # away from the kinks: the switches and the blends' ends)
    kinks = np.array([t_split, t_split + T, t_unite, t_unite + T])
    for k in range(k0 - 10, round((t_unite + T) / dt) + 10):
        if np.min(np.abs(k * dt - kinks)) < 1.5 * dt:
            continue
        fd = (outs[k + 1].reference.positions - outs[k - 1].reference.positions) / (2 * dt)
        np.testing.assert_allclose(outs[k].reference.velocities, fd, atol=1e-2)
    # rejoined: after the unite's blend the slots are the common square again
    end = outs[round(t_unite / dt) + round(T / dt) + 2]
    assert end.mode == "three" and end.neighbours is None
    np.testing.assert_allclose(end.reference.offsets, SQUARE, atol=1e-12)


def test_manual_fire_respects_the_automaton():
    raw = {"initial": "a", "vertices": {"a": {}, "b": {}},
           "edges": [{"from": "a", "label": "go", "to": "b"}]}
    sup = Supervisor(parse_automaton(raw, 4, 2, "f"))
    assert not sup.fire("stop")
    assert sup.fire("go")
    out = sup.update(0, 0.0, SQUARE, np.zeros_like(SQUARE), (), _base(0.0))
    assert out.mode == "b" and out.events[0]["guard"] == "manual"


def test_shape_links():
    assert shape_links(SQUARE) == ((0, 1), (0, 3), (1, 2), (2, 3))
    hexagon = offsets(FormationConfig(shape="circle", radius=1.0), 6, 2)
    assert len(shape_links(hexagon)) == 6
    grid = offsets(FormationConfig(shape="grid", spacing=1.0, columns=3), 6, 2)
    assert len(shape_links(grid)) == 7


def test_fig1_fires_all_six_events_in_order():
    """The showcase scene on the kinematic loop: form, transform 1, split, unite,
    transform 2, dismiss."""
    sc = load_scenario(SCENES / "hinf_fig1.yaml")
    obstacles = obstacles_from_configs(sc.obstacles, 2)
    sup = build_supervisor(sc, obstacles, 0.1)
    p0, _ = initial_state(sc)
    ref = make_reference(sc, p0)
    x = p0
    for k in range(int(46.0 / 0.1)):
        out = sup.update(k, k * 0.1, x, np.zeros_like(x), obstacles, ref.sample(k * 0.1))
        x = out.reference.positions if out.active.any() else x + 0.1 * out.reference.velocities
    labels = [e["label"] for e in sup.events if not e["deferred"]]
    assert labels == ["form", "transform 1", "split", "unite", "transform 2", "dismiss"]
    assert sup.mode == "free"
