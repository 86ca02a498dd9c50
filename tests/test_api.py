"""The public API: docs/api.md's examples run as written; Simulation is the loop run uses;
controllers from outside the package work by name, module path and file path."""

from __future__ import annotations

import re
import sys
import textwrap
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import mjformation as mjf
from mjformation.cli import main
from mjformation.controllers.describe import DOCS_BEGIN, markdown_tables

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

EXTERNAL = textwrap.dedent('''
    """A controller outside the package."""
    from dataclasses import dataclass

    import numpy as np

    import mjformation as mjf


    @dataclass(frozen=True)
    class GainParams:
        gain: float = mjf.param(1.5, unit="1/s^2", doc="position gain")


    class GainController(mjf.Controller):
        """Proportional slot tracking with velocity damping."""

        name = "gain_ext"
        Params = GainParams

        def reset(self, setup):
            self.umax = setup.model.max_input

        def __call__(self, obs):
            r = obs.reference
            u = self.params.gain * (r.positions - obs.positions) + 2.0 * (r.velocities
                                                                        - obs.velocities)
            return mjf.Command(u=np.clip(u, -self.umax, self.umax), kind="acceleration")
''')


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def test_every_api_doc_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = _python_blocks(DOCS / "api.md")
    assert len(blocks) >= 5
    module = types.ModuleType("docs_api")  # dataclasses look their module up in sys.modules
    monkeypatch.setitem(sys.modules, "docs_api", module)
    namespace = module.__dict__
    for i, block in enumerate(blocks):
        try:
            exec(compile(block, f"docs/api.md block {i + 1}", "exec"), namespace)
        except Exception as exc:  # name the block that failed
            raise AssertionError(f"docs/api.md python block {i + 1} failed: {exc!r}") from exc


def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (block,) = _python_blocks(ROOT / "README.md")
    exec(compile(block, "README.md", "exec"), {"__name__": "readme"})


def _short(name="wave_many", steps=30, **extra):
    return mjf.load_scenario(name, overrides={"sim.steps": steps, **extra})


@pytest.mark.parametrize("controller, plant", [("mpc", "mujoco"), ("clf_cbf", "linear"),
                                               ("lqr", "mujoco")])
def test_simulation_steps_equal_run(controller, plant):
    sc = _short()
    ref = mjf.run(sc, controller=controller, plant=plant).trajectory
    sim = mjf.Simulation(sc, controller=controller, plant=plant)
    sim.reset()
    while not sim.done:
        sim.step()
    mine = sim.trajectory()
    for name in ("positions", "velocities", "commands", "ref_positions", "status"):
        assert np.array_equal(getattr(ref, name), getattr(mine, name)), name


def test_reset_with_a_seed_is_reproducible_and_differs_from_another():
    sc = _short("straight_none", steps=5, **{"agents.initial.kind": "random",
                                            "agents.initial.low": -3, "agents.initial.high": 3})
    sim = mjf.Simulation(sc, plant="linear")
    a = sim.reset(seed=3).positions
    b = sim.reset(seed=3).positions
    c = sim.reset(seed=4).positions
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_caller_commands_are_applied_and_bad_ones_brake():
    sc = _short(steps=3)
    sim = mjf.Simulation(sc, plant="linear")
    obs = sim.reset()
    u = np.full_like(obs.positions, 0.5)
    obs1, info = sim.step(u)
    dt = sc.sim.control_period
    assert np.allclose(obs1.positions, obs.positions + obs.velocities * dt + 0.5 * u * dt ** 2)
    assert info.controller_time == 0.0 and not info.command.info.fallback
    _, info = sim.step(np.full_like(u, np.nan))
    assert info.command.info.fallback and np.all(np.isfinite(info.command.u))
    _, info = sim.step(np.zeros((1, 1)))
    assert info.command.info.fallback and info.done
    with pytest.raises(RuntimeError, match="over"):
        sim.step()


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        mjf.Simulation(_short(steps=2)).step()


def test_external_controller_by_file_from_yaml_and_cli(tmp_path, monkeypatch, capsys):
    (tmp_path / "ext_ctrl.py").write_text(EXTERNAL)
    (tmp_path / "scene.yaml").write_text(textwrap.dedent("""
        name: ext
        sim: {steps: 20, control_period: 0.1}
        reference: {kind: straight, velocity: [1, 0]}
        controller: ext_ctrl.py:GainController
        gain_ext: {gain: 3.0}
    """))
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the file is found relative to the scenario, not the cwd
    sc = mjf.load_scenario(tmp_path / "scene.yaml")
    result = mjf.run(sc)
    assert result.metrics["controller"] == "gain_ext"
    assert result.metrics["termination"] == "completed"
    assert sc.params_for("gain_ext") == {"gain": 3.0}
    rc = main(["run", str(tmp_path / "scene.yaml"), "--no-video", "--no-plots", "--quiet",
               "--out", str(tmp_path / "run1")])
    assert rc == 0
    rc = main(["run", "wave_none", "--controller", str(tmp_path / "ext_ctrl.py") +
               ":GainController", "--set", "gain_ext.gain=2", "--set", "sim.steps=10",
               "--no-video", "--no-plots", "--quiet", "--out", str(tmp_path / "run2")])
    assert rc == 0
    capsys.readouterr()
    assert main(["describe", str(tmp_path / "ext_ctrl.py") + ":GainController"]) == 0
    out = capsys.readouterr().out
    assert "gain_ext" in out and "position gain" in out and "1/s^2" in out


def test_bad_external_parameters_are_input_errors(tmp_path, capsys):
    (tmp_path / "ext_ctrl.py").write_text(EXTERNAL)
    spec = str(tmp_path / "ext_ctrl.py") + ":GainController"
    rc = main(["check", "wave_none", "--controller", spec, "--set", "gain_ext.gian=2"])
    assert rc == 2
    assert "gain_ext.gian" in capsys.readouterr().err
    rc = main(["check", "wave_none", "--controller", str(tmp_path / "nope.py") + ":X"])
    assert rc == 2
    assert "nope.py" in capsys.readouterr().err


def test_register_controller_checks_the_class():
    with pytest.raises(TypeError, match="not a subclass"):
        mjf.register_controller(object)

    class NoName(mjf.Controller):
        Params = type(None)

        def reset(self, setup): ...

        def __call__(self, obs): ...

    with pytest.raises(ValueError, match="identifier"):
        mjf.register_controller(NoName)

    @dataclass(frozen=True)
    class P:
        x: float

    class NeedsValue(NoName):
        name = "needs_value"
        Params = P

    with pytest.raises(TypeError, match="default"):
        mjf.register_controller(NeedsValue)

    @dataclass(frozen=True)
    class Q:
        x: float = 1.0

    class Shadow(NoName):
        name = "mpc"
        Params = Q

    with pytest.raises(ValueError, match="built-in"):
        mjf.register_controller(Shadow)

    class Taken(NoName):
        name = "taken_once"
        Params = Q

    class TakenAgain(Taken):
        pass

    mjf.register_controller(Taken)
    mjf.register_controller(Taken)  # the same class again is harmless
    with pytest.raises(ValueError, match="already registered"):
        mjf.register_controller(TakenAgain)


def test_describe_prints_every_parameter_with_unit_and_meaning(capsys):
    assert main(["describe", "mpc"]) == 0
    out = capsys.readouterr().out
    assert "horizon" in out and "parameters" in out
    assert main(["describe", "no_such_controller"]) == 2
    assert "unknown controller" in capsys.readouterr().err


def test_scenario_docs_controller_tables_are_current():
    text = (DOCS / "scenario.md").read_text()
    assert DOCS_BEGIN in text, "docs/scenario.md lacks the generated controller tables"
    generated = markdown_tables()
    assert generated in text, "docs/scenario.md's controller tables are stale: run `make docs`"


def test_list_names_the_registered_controllers(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("lqr", "clf_cbf", "mpc", "hinf", "lqr_thesis"):
        assert re.search(rf"^\s+{name}\s", out, re.M), name
