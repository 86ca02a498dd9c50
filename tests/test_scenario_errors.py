"""Every bad input gives a ScenarioError naming the file, the key path and the value, and the
CLI turns it into one line on stderr with exit code 2."""

import math

import pytest
import yaml

from mjformation.cli import main
from mjformation.core.errors import ScenarioError
from mjformation.scenario.load import load_scenario, load_scenario_dict

from .conftest import SCENES, make_raw

BAD = [
    # (changes, key in message, value shown)
    ({"sim": {"timestep": 0.0}}, "sim.timestep", "0.0"),
    ({"sim": {"timestep": -0.01}}, "sim.timestep", "-0.01"),
    ({"sim": {"control_period": 0.015}}, "sim.control_period", "0.015"),
    ({"sim": {"steps": "many"}}, "sim.steps", "'many'"),
    ({"sim": {"plant": "bullet"}}, "sim.plant", "'bullet'"),
    ({"sim": {"bogus": 1}}, "sim.bogus", "1"),
    ({"agents": {"radius": math.nan}}, "agents.radius", "nan"),
    ({"agents": {"radius": -1.0}}, "agents.radius", "-1.0"),
    ({"agents": {"count": 0}}, "agents.count", "0"),
    ({"agents": {"dim": 4}}, "agents.dim", "4"),
    ({"agents": {"mass": True}}, "agents.mass", "True"),
    ({"agents": {"dynamics": "unicycle"}}, "agents.dynamics", "'unicycle'"),
    ({"agents": {"initial": {"kind": "explicit", "positions": [[0, 0], [0.1, 0], [5, 5]]}}},
     "agents.initial", "[[0.0, 0.0], [0.1, 0.0]]"),
    ({"agents": {"initial": {"kind": "explicit", "positions": [[0, 0], [1, 0]]}}},
     "agents.initial.positions", "2"),
    ({"agents": {"initial": {"kind": "origin"}}, "sim": {"plant": "mujoco"}},
     "agents.initial.kind", "'origin'"),
    ({"formation": {"shape": "star"}}, "formation.shape", "'star'"),
    ({"formation": {"radius": 0}}, "formation.radius", "0"),
    ({"reference": {"kind": "spiral"}}, "reference.kind", "'spiral'"),
    ({"reference": {"kind": "wave", "amplitud": 1}}, "reference.amplitud", "1"),
    ({"reference": {"kind": "straight", "velocity": [1, 2, 3]}}, "reference.velocity",
     "[1, 2, 3]"),
    ({"obstacles": [{"kind": "sphere", "center": [0, 0], "radius": -2}]}, "obstacles.0.radius",
     "-2"),
    ({"obstacles": [{"kind": "blob", "center": [0, 0]}]}, "obstacles.0.kind", "'blob'"),
    ({"obstacles": [{"kind": "box", "center": [0, 0, 0], "half_sizes": [1, 1, 1]}]},
     "obstacles.0.center", "[0.0, 0.0, 0.0]"),
    ({"obstacles": [{"kind": "cylinder", "center": [0.9, 0], "radius": 0.5, "height": 1}]},
     "agents.initial", "[1.0, 0.0]"),
    ({"obstacles": [{"kind": "mesh", "center": [0, 9], "file": "nope.stl"}]},
     "obstacles.0.file", "'nope.stl'"),
    ({"render": {"camera": "drone"}}, "render.camera", "'drone'"),
    ({"render": {"width": -640}}, "render.width", "-640"),
    ({"controller": "pid"}, "controller", "'pid'"),
    ({"lqr": {"q": -1.0}}, "lqr.q", "-1.0"),
    ({"lqr": {"qq": 1.0}}, "lqr.qq", "1.0"),
    ({"wheels": 3}, "wheels", "3"),
]


@pytest.mark.parametrize("changes,key,value", BAD, ids=[b[1] for b in BAD])
def test_bad_input_names_file_key_value(changes, key, value):
    raw = make_raw(**changes)
    with pytest.raises(ScenarioError) as info:
        load_scenario_dict(raw, source="bad.yaml")
    msg = str(info.value)
    assert msg.startswith("bad.yaml: "), msg
    assert f": {key} = " in msg, msg
    assert value in msg, msg
    assert "\n" not in msg


def test_builtin_scenarios_all_load():
    paths = sorted(SCENES.glob("*.yaml"))
    assert len(paths) >= 11
    for p in paths:
        sc = load_scenario(p)
        assert sc.sim.steps > 0


def test_override_sets_typed_values():
    sc = load_scenario(SCENES / "wave_one.yaml", ["sim.steps=7", "obstacles.0.radius=3",
                                                   "controller=lqr", "lqr.q=2"])
    assert sc.sim.steps == 7 and sc.obstacles[0].radius == 3.0 and sc.params_for()["q"] == 2


def test_cli_bad_input_exit_2_one_line(tmp_path, capsys):
    f = tmp_path / "s.yaml"
    raw = make_raw(agents={"radius": -0.5})
    f.write_text(yaml.safe_dump(raw))
    code = main(["run", str(f), "--no-video"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and "agents.radius = -0.5" in err and str(f) in err
    assert "Traceback" not in err


def test_cli_bad_override_and_missing_file(tmp_path, capsys):
    assert main(["check", str(SCENES / "wave_one.yaml"), "--set", "sim.dt"]) == 2
    assert "--set" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "missing.yaml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    f = tmp_path / "broken.yaml"
    f.write_text("sim: [1, 2\n")
    assert main(["check", str(f)]) == 2
    assert "invalid YAML" in capsys.readouterr().err


def test_cli_debug_shows_traceback(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(make_raw(agents={"radius": -0.5})))
    with pytest.raises(ScenarioError):
        main(["check", str(f), "--debug"])


REFERENCE_BAD = [
    ({"kind": "wave", "amplitude": "abc"}, "reference.amplitude", "'abc'"),
    ({"kind": "helix", "radius": -1}, "reference.radius", "-1"),
    ({"kind": "helix", "radius": "abc"}, "reference.radius", "'abc'"),
    ({"kind": "shifting_wave", "shift_blocks": 5}, "reference.shift_blocks", "5"),
    ({"kind": "shifting_wave", "amplitudes": []}, "reference.amplitudes", "[]"),
    ({"kind": "wave", "length": 0.5}, "reference.length", "0.5"),
    ({"kind": "wave", "start": [math.nan, 0.0]}, "reference.start", "nan"),
    ({"kind": "waypoints", "points": [[0, 0]]}, "reference.points", "[[0, 0]]"),
    ({"kind": "waypoints", "points": [[0, 0], [1, 1]], "loop": "yes"}, "reference.loop",
     "'yes'"),
]


@pytest.mark.parametrize("ref,key,value", REFERENCE_BAD, ids=[r[1] + str(i) for i, r in
                                                              enumerate(REFERENCE_BAD)])
def test_bad_reference_parameters(ref, key, value):
    with pytest.raises(ScenarioError) as info:
        load_scenario_dict(make_raw(reference=ref), source="bad.yaml")
    msg = str(info.value)
    assert f"bad.yaml: {key} = " in msg and value in msg, msg


def test_bad_list_index_and_gl_variable(capsys, monkeypatch):
    assert main(["check", str(SCENES / "wave_one.yaml"), "--set", "obstacles.9.radius=1"]) == 2
    err = capsys.readouterr().err
    assert "obstacles.9.radius = '1'" in err and "no such list index" in err
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    assert main(["check", str(SCENES / "wave_one.yaml")]) == 2
    assert "MUJOCO_GL = 'nonsense'" in capsys.readouterr().err


@pytest.mark.parametrize("name, params, field", [
    ("mpc", {"max_iter": True}, "max_iter"),            # a bool is not an iteration count
    ("mpc", {"relinearize": -1}, "relinearize"),
    ("clf_cbf", {"all_pairs_max_agents": -2}, "all_pairs_max_agents"),
    ("mpc_nlp", {"max_iter": 0}, "max_iter"),
    ("lqr", {"q": float("nan")}, "q"),
    ("hinf", {"rho": float("inf")}, "rho"),
    ("mpc_thesis", {"velocity_noise": -0.1}, "velocity_noise"),
])
def test_controller_parameter_checks_name_the_field_and_value(name, params, field):
    from mjformation.controllers import make_controller
    from mjformation.core.validation import ParamError

    with pytest.raises(ParamError) as info:
        make_controller(name, params)
    assert info.value.field == field and "got" in str(info.value)
