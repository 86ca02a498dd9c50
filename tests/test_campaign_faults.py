"""Campaign hygiene under faults and hostile input (issue 15, items 4 and 5).

Killed parents take their workers with them; corrupt records are moved aside and re-run;
nothing is written before every argument is valid; files the campaign did not write are never
touched, symlinks never followed; write errors, bad flags and bad names are one line.
"""

from __future__ import annotations

import errno
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mjformation.campaign import files as campaign_files
from mjformation.campaign.runner import run_campaign
from mjformation.campaign.spec import RunSpec
from mjformation.cli.main import main
from mjformation.core.errors import ScenarioError

from .conftest import ROOT, SCENES

psutil = pytest.importorskip("psutil")

SHORT = ["--set", "sim.steps=5", "--executor", "serial", "--quiet"]
COMPARE = ["compare", "--trajectories", "straight", "--obstacles", "none", "--rows", "LQR"]


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` with its bytes and mtime (what "nothing written" means)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"",
                                         p.lstat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


def one_line_error(capsys, code, expected=2) -> str:
    err = capsys.readouterr().err
    assert code == expected, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def campaign_file(tmp_path: Path, **keys) -> Path:
    data = {"base": str(SCENES / "wave_one.yaml"), "controllers": ["lqr"],
            "plants": ["linear"], "grid": {"sim.seed": [0, 1]}, **keys}
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps(data))
    return path


# --- workers die with their parent ---------------------------------------------------------

def _start_local_compare(out: Path) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.Popen([sys.executable, "-m", "mjformation.cli", *COMPARE[:1],
                             "--rows", "MPC h=10", "--trajectories", "wave", "shifting_wave",
                             "--obstacles", "many", "--seeds", "4", "--executor", "local",
                             "--workers", "2", "--quiet", "--out", str(out)],
                            cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _workers_started(proc: subprocess.Popen, n: int = 2, timeout: float = 120) -> list:
    parent = psutil.Process(proc.pid)
    deadline = time.time() + timeout
    while time.time() < deadline:
        kids = [k for k in parent.children() if "resource_tracker" not in " ".join(k.cmdline())]
        if len(kids) >= n:
            return parent.children(recursive=True)
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    raise AssertionError("the pool did not start")


def _gone(procs, timeout: float = 15) -> list:
    deadline = time.time() + timeout
    alive = procs
    while time.time() < deadline:
        alive = []
        for p in procs:
            try:
                if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                    alive.append(p)
            except psutil.NoSuchProcess:
                pass
        if not alive:
            break
        time.sleep(0.1)
    return alive


def _eof(stream, timeout: float = 15) -> bool:
    """The pipe's every writer is gone (nothing holds the parent's stdout any more)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        ready, _, _ = select.select([stream], [], [], 0.2)
        if ready and not os.read(stream.fileno(), 65536):
            return True
    return False


def test_sigkill_of_the_parent_kills_the_local_workers(tmp_path):
    proc = _start_local_compare(tmp_path / "out")
    try:
        kids = _workers_started(proc)
        time.sleep(3)  # the workers are importing / running
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, not its group
        proc.wait()
        assert _eof(proc.stdout), "a worker still holds the parent's stdout"
        assert not _gone(kids)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sigint_or_sigterm_of_the_parent_stops_the_pool(tmp_path, signum):
    proc = _start_local_compare(tmp_path / "out")
    try:
        kids = _workers_started(proc)
        time.sleep(3)
        os.kill(proc.pid, signum)  # the parent only: it terminates its workers
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 128 + signum, err.decode()
        assert "Traceback" not in err.decode() and "--resume" in err.decode()
        assert not _gone(kids, timeout=5)
        summary = json.loads((tmp_path / "out" / "summary.json").read_text())
        assert summary["interrupted"] and summary["signal"] == signal.Signals(signum).name
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# --- records -------------------------------------------------------------------------------

def test_corrupt_record_is_moved_aside_and_rerun(tmp_path, capsys):
    path = campaign_file(tmp_path)
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), *SHORT]) == 0
    records = sorted((out / "records").glob("*.json"))
    assert len(records) == 2
    good = records[1].read_bytes()
    records[0].write_text(records[0].read_text()[:40])  # truncated (a full disk, a kill)
    capsys.readouterr()

    # without --resume the folder is refused, untouched
    before = snapshot(out)
    one_line_error(capsys, main(["campaign", str(path), "--out", str(out), *SHORT]))
    assert snapshot(out) == before

    assert main(["campaign", str(path), "--out", str(out), "--resume", *SHORT]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "runs again" in err and "Traceback" not in err
    assert (out / "records" / (records[0].name + ".corrupt")).is_file()
    assert json.loads(records[0].read_text())["status"] == "ok"  # re-run
    assert records[1].read_bytes() == good  # the good one was kept
    assert json.loads((out / "summary.json").read_text())["quarantined"] == [records[0].stem]


def test_record_of_another_shape_is_not_a_record(tmp_path, capsys):
    spec = RunSpec(scenario=str(SCENES / "wave_one.yaml"), overrides=("sim.steps=5",),
                   controller="lqr", plant="linear")
    run_campaign([spec], tmp_path, "serial", progress=False)
    rec = tmp_path / "records" / f"{spec.with_seed(0).key}.json"
    for text in ("[1, 2]", '{"key": "other", "status": "ok", "spec": {}}', "\xff\xfe"):
        rec.write_text(text)
        res = run_campaign([spec], tmp_path, "serial", resume=True, progress=False)
        assert res.ran == 1 and len(res.quarantined) == 1
    assert len(list((tmp_path / "records").glob("*.corrupt*"))) == 3
    assert "Traceback" not in capsys.readouterr().err


# --- nothing written before every argument is valid ----------------------------------------

def test_refused_seeds_leave_the_folder_untouched(tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*COMPARE, "--seeds", "2", "--out", str(out), *SHORT]) == 0
    capsys.readouterr()
    before = snapshot(out)
    line = one_line_error(capsys, main([*COMPARE, "--seeds", "3", "--out", str(out), *SHORT]))
    assert "--resume" in line
    assert snapshot(out) == before  # campaign.json, summary.json and records as they were


@pytest.mark.parametrize("workers", ["-1", "0", "two"])
def test_workers_must_be_a_positive_integer(tmp_path, capsys, workers):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main([*COMPARE, "--out", str(out), "--executor", "local", "--workers", workers])
    assert exc.value.code == 2 and "positive integer" in capsys.readouterr().err
    assert not out.exists()
    spec = RunSpec(scenario=str(SCENES / "wave_one.yaml"), controller="lqr")
    with pytest.raises(ScenarioError, match="positive integer"):
        run_campaign([spec], out, "local", workers=int(workers) if workers != "two" else 0.5,
                     progress=False)
    assert not out.exists()


@pytest.mark.parametrize("argv, message", [
    (["--executor", "local", "--address", "127.0.0.1:6379"], "only with --executor ray"),
    (["--executor", "serial", "--address", "auto"], "only with --executor ray"),
    (["--executor", "ray", "--address", "127.0.0.1"], "host:port"),
    (["--executor", "ray", "--address", "ray://127.0.0.1:x"], "host:port"),
    (["--executor", "ray", "--address", "127.0.0.1:1"], "no Ray cluster answers"),
])
def test_address_errors_are_one_line(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    line = one_line_error(capsys, main([*COMPARE, "--out", str(out), "--quiet", *argv]))
    assert message in line and "--address" in line
    assert not out.exists()


@pytest.mark.ray
def test_address_auto_without_a_cluster_is_one_line(tmp_path):
    pytest.importorskip("ray")
    if Path("/tmp/ray/ray_current_cluster").exists():
        pytest.skip("a Ray cluster runs on this machine")
    out = tmp_path / "out"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    env.pop("RAY_ADDRESS", None)
    proc = subprocess.run([sys.executable, "-m", "mjformation.cli", *COMPARE, "--out",
                           str(out), "--quiet", "--executor", "ray", "--address", "auto",
                           "--set", "sim.steps=5"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("mjformation")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "--address = 'auto'" in lines[0]
    assert not out.exists()


def test_campaign_seed_against_the_file_seed(tmp_path, capsys):
    path = campaign_file(tmp_path, seed=3)
    out = tmp_path / "out"
    line = one_line_error(capsys, main(["campaign", str(path), "--out", str(out), "--seed", "5",
                                        *SHORT]))
    assert "--set seed=5" in line and not out.exists()
    assert main(["campaign", str(path), "--out", str(out), "--set", "seed=5", *SHORT]) == 0
    assert json.loads((out / "campaign.json").read_text())["seed"] == 5
    other = tmp_path / "same"
    assert main(["campaign", str(path), "--out", str(other), "--seed", "3", *SHORT]) == 0


# --- the output folder ---------------------------------------------------------------------

def test_unrelated_results_md_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.md").write_text("my notes\n")
    line = one_line_error(capsys, main([*COMPARE, "--out", str(out), *SHORT]))
    assert "results.md" in line
    assert (out / "results.md").read_text() == "my notes\n"
    assert sorted(p.name for p in out.iterdir()) == ["results.md"]


def test_symlinks_are_never_written_through(tmp_path, capsys):
    victim = tmp_path / "victim.md"
    victim.write_text("precious\n")
    out = tmp_path / "out"
    # a symlinked results.md that no campaign wrote: refused
    out.mkdir()
    (out / "results.md").symlink_to(victim)
    one_line_error(capsys, main([*COMPARE, "--out", str(out), *SHORT]))
    (out / "results.md").unlink()
    # a campaign's own results.md replaced by a link: the link is replaced, not followed
    assert main([*COMPARE, "--out", str(out), *SHORT]) == 0
    (out / "results.md").unlink()
    (out / "results.md").symlink_to(victim)
    capsys.readouterr()
    assert main([*COMPARE, "--out", str(out), "--resume", *SHORT]) == 0
    assert victim.read_text() == "precious\n"
    assert not (out / "results.md").is_symlink() and "LQR" in (out / "results.md").read_text()
    # symlinked folders: refused
    capsys.readouterr()
    link = tmp_path / "link"
    link.symlink_to(out)
    assert "symlink" in one_line_error(capsys, main([*COMPARE, "--out", str(link), *SHORT]))
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "records").symlink_to(tmp_path)
    assert "symlink" in one_line_error(capsys, main([*COMPARE, "--out", str(fresh), *SHORT]))


def test_out_that_is_a_file_or_read_only(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert "not a folder" in one_line_error(capsys, main([*COMPARE, "--out", str(target),
                                                          *SHORT]))
    if os.geteuid() == 0:
        return  # root writes anywhere
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert "writable" in one_line_error(capsys, main([*COMPARE, "--out", str(ro / "x"),
                                                          *SHORT]))
    finally:
        ro.chmod(0o700)


def test_disk_full_is_one_line(tmp_path, capsys, monkeypatch):
    def full(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(campaign_files, "_write_all", full)
    out = tmp_path / "out"
    line = one_line_error(capsys, main([*COMPARE, "--out", str(out), *SHORT]), expected=1)
    assert "No space left on device" in line and "campaign.json" in line
    assert not [p for p in out.rglob("*") if p.name.startswith(".tmp-")]


# --- names ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["../../escaped", "/tmp/absolute", "two\nlines", "a/b", "",
                                  ".hidden", "x" * 101, 5])
def test_hostile_campaign_names_are_refused(tmp_path, capsys, monkeypatch, name):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    path = campaign_file(tmp_path, name=name)
    line = one_line_error(capsys, main(["campaign", str(path), *SHORT]))
    assert "c.yaml: name" in line and "\n" not in line
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b", "c.yaml"]


def test_names_from_file_names_are_slugs(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = campaign_file(tmp_path)
    spaced = tmp_path / "my study\n.yaml"
    path.rename(spaced)
    assert main(["campaign", str(spaced), *SHORT]) == 0
    (made,) = (tmp_path / "results").iterdir()
    assert made.name.startswith("my study") and made.name.isprintable()
    assert (made / "results.md").is_file()
    bad = campaign_file(tmp_path, runs=[{"label": "a\nb"}])
    one_line_error(capsys, main(["campaign", str(bad), "--out", "x", *SHORT]))
    bad = campaign_file(tmp_path, video=5)
    assert "video" in one_line_error(capsys, main(["campaign", str(bad), "--out", "x", *SHORT]))
    assert not (tmp_path / "x").exists()


# --- --safety ------------------------------------------------------------------------------

def test_safety_flag_overrides_every_run(tmp_path, capsys):
    def overrides(out):
        specs = json.loads((out / "campaign.json").read_text())["specs"]
        return [s["overrides"] for s in specs]

    path = campaign_file(tmp_path)
    sweep = ["sweep", "wave_one", "--grid", "sim.seed=0,1", "--metric", "energy"]
    for argv in ([*COMPARE, "--seeds", "1"], sweep, ["campaign", str(path)]):
        out = tmp_path / argv[0]
        assert main([*argv, "--out", str(out), "--safety", "cbf", *SHORT]) == 0, \
            capsys.readouterr().err
        assert all("safety.filter=cbf" in ov for ov in overrides(out))
    with pytest.raises(SystemExit):
        main([*COMPARE, "--safety", "magic"])
