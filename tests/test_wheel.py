"""The wheel: built from this checkout, installed non-editable into a fresh venv, used from
another directory. The scenes and assets must come from inside the installed package.

The fresh venv reuses this environment's dependencies through a ``.pth`` line (so the test
needs no network); mjformation itself comes only from the wheel, since that line adds a plain
path (its own ``.pth`` files, such as the editable install's finder, are not processed).
"""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(ROOT)], check=True, cwd=out)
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
