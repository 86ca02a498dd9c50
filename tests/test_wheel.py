"""The wheel: built from this checkout, installed non-editable into a fresh venv, used from
another directory. The scenes and assets must come from inside the installed package.

The fresh venv reuses this environment's dependencies through a ``.pth`` line (so the test
needs no network); mjformation itself comes only from the wheel, since that line adds a plain
path (its own ``.pth`` files, such as the editable install's finder, are not processed).
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    # built from a copy: setuptools builds in the source tree (build/, *.egg-info), and two
    # test workers building there at once would race
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("mjformation", "scenes", "assets"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(src)], check=True, cwd=out)
    (whl,) = out.glob("mjformation-*.whl")
    return whl


def test_wheel_carries_scenes_and_assets(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    scenes = {p.name for p in (ROOT / "scenes").glob("*.yaml")}
    packaged = {Path(n).name for n in names if n.startswith("mjformation/_data/scenes/")}
    assert scenes and scenes <= packaged
    assert "mjformation/_data/assets/rock.stl" in names
    assert "mjformation/py.typed" in names
    assert not any(n.startswith(("scenes/", "assets/", "tests/")) for n in names)


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                              "['purelib'])"], check=True, capture_output=True,
                             text=True).stdout.strip()
    deps = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib) / "mjformation_test_deps.pth").write_text("\n".join(deps) + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                    str(wheel)], check=True)
    return venv


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MJFORMATION_ASSETS")}
    env["MUJOCO_GL"] = env.get("MUJOCO_GL", "egl")
    return env


def test_installed_wheel_runs_the_demo_from_elsewhere(installed, tmp_path):
    py = installed / "bin" / "python"
    where = subprocess.run([str(py), "-c", "import mjformation, mjformation.core.paths as p; "
                            "print(mjformation.__file__); print(p.SCENES_DIR); "
                            "print(p.ASSETS_DIR)"], cwd=tmp_path, env=_env(), check=True,
                           capture_output=True, text=True).stdout.split()
    assert all(str(installed) in w for w in where), where
    proc = subprocess.run([str(installed / "bin" / "mjformation"), "run", "demo", "--no-video",
                           "--quiet", "--out", "demo_run"], cwd=tmp_path, env=_env(),
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "demo_run" / "metrics.json").is_file()


def test_installed_wheel_python_api_matches_the_cli(installed, tmp_path):
    py = installed / "bin" / "python"
    code = ("import json, mjformation as m; r = m.run(m.load_scenario('wave_many'), "
            "controller='mpc'); print(json.dumps(r.metrics['energy']))")
    api = subprocess.run([str(py), "-c", code], cwd=tmp_path, env=_env(), check=True,
                         capture_output=True, text=True).stdout.strip().splitlines()[-1]
    subprocess.run([str(installed / "bin" / "mjformation"), "run", "wave_many", "--controller",
                    "mpc", "--no-video", "--no-plots", "--quiet", "--out",
                    "cli_run"], cwd=tmp_path, env=_env(), check=True, capture_output=True)
    cli = json.loads((tmp_path / "cli_run" / "metrics.json").read_text())["energy"]
    assert float(api) == cli


def test_an_installed_package_publishes_a_controller_by_entry_point(installed, tmp_path):
    """A package outside mjformation names its controller in the entry-point group; it then
    appears in ``mjformation list`` and runs by plain name from YAML and ``--controller``."""
    pkg = tmp_path / "extpkg"
    (pkg / "mjf_ext").mkdir(parents=True)
    (pkg / "mjf_ext" / "__init__.py").write_text(
        "import numpy as np\nfrom dataclasses import dataclass\nimport mjformation as mjf\n\n\n"
        "@dataclass(frozen=True)\nclass P:\n    gain: float = mjf.param(2.0, doc='gain')\n\n\n"
        "class Hold(mjf.Controller):\n    \"\"\"Brakes every agent to a stop.\"\"\"\n"
        "    name = 'hold'\n    Params = P\n\n    def reset(self, setup):\n        pass\n\n"
        "    def __call__(self, obs):\n"
        "        return mjf.Command(u=-self.params.gain * obs.velocities, kind='acceleration')\n")
    (pkg / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools>=68"]\nbuild-backend = "setuptools.build_meta"\n'
        '[project]\nname = "mjf-ext"\nversion = "0.0.1"\n'
        '[project.entry-points."mjformation.controllers"]\nhold = "mjf_ext:Hold"\n')
    py = installed / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--no-index", str(pkg)], check=True, cwd=tmp_path, env=_env())
    exe = str(installed / "bin" / "mjformation")
    listing = subprocess.run([exe, "list"], cwd=tmp_path, env=_env(), check=True,
                             capture_output=True, text=True).stdout
    assert "hold" in listing and "Brakes every agent" in listing
    (tmp_path / "hold.yaml").write_text("sim: {steps: 5}\ncontroller: hold\nhold: {gain: 3}\n")
    for args in (["run", "hold.yaml"], ["run", "wave_none", "--controller", "hold"]):
        proc = subprocess.run([exe, *args, "--no-video", "--no-plots", "--quiet", "--out",
                               f"out_{len(args)}"], cwd=tmp_path, env=_env(),
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        metrics = json.loads((tmp_path / f"out_{len(args)}" / "metrics.json").read_text())
        assert metrics["controller"] == "hold"
