"""Run folders as transactions (issue 15, items 1-3 and 5's outputs): the output location is
checked before any work, the run is staged in ``<out>.partial`` and renamed into place with a
manifest, signals keep what was computed, a killed run resumes bit-identically.

Signals are sent by the process to itself at chosen points (the handlers are the real ones);
SIGKILL needs a child process. Runs are 20-60 steps of the linear plant.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from mjformation.api import load_scenario, run
from mjformation.cli.main import main
from mjformation.core.trajectory import Trajectory
from mjformation.outputs import folder as F
from mjformation.outputs import run_folder as RF
from mjformation.outputs.resume import COMPARED, TIMING_FIELDS
from mjformation.sim.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
QUICK = ["wave_one", "--plant", "linear", "--set", "sim.steps=20", "--quiet", "--no-video"]


def _run(out: Path, *extra: str, steps: int = 20, plots: bool = False) -> int:
    args = ["run", *QUICK, "--out", str(out), *extra, *(() if plots else ("--no-plots",))]
    args[args.index("sim.steps=20")] = f"sim.steps={steps}"
    return main(args)


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def _verified(folder: Path) -> dict:
    """The manifest, after checking every listed file's digest."""
    man = _manifest(folder)
    for name, entry in man["files"].items():
        assert F.sha256_file(folder / name) == entry["sha256"], name
    return man


def _signal_at_step(monkeypatch, k: int, sig: int) -> None:
    real = Simulation.step

    def step(self, *a, **kw):
        if self.current_step == k:
            os.kill(os.getpid(), sig)
        return real(self, *a, **kw)

    monkeypatch.setattr(Simulation, "step", step)


def _same_run(a: Trajectory, b: Trajectory) -> None:
    for name in COMPARED:
        if name not in TIMING_FIELDS:
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.events == b.events


# ----------------------------------------------------------------------------- the location
def test_complete_run_has_a_manifest_with_digests_and_no_leftovers(tmp_path):
    out = tmp_path / "r"
    assert _run(out, plots=True) == 0
    man = _verified(out)
    assert man["status"] == "complete" and man["steps"] == man["n_steps"] == 20
    assert man["scenario_sha256"] == RF.scenario_hash(load_scenario(
        "wave_one", ["sim.steps=20", "sim.plant=linear"]))
    assert {"metrics.json", "trajectory.npz", "top_view.png", "run.json"} <= set(man["files"])
    assert sorted(p.name for p in out.iterdir()) == sorted([*man["files"], "manifest.json"])
    assert not (tmp_path / "r.partial").exists() and len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize("case", ["file", "symlink", "foreign", "parent_file", "run"])
def test_unusable_location_is_one_line_exit_2_before_any_work(tmp_path, capsys, monkeypatch,
                                                              case):
    out = tmp_path / "r"
    if case == "file":
        out.write_text("x")
    elif case == "symlink":
        (tmp_path / "real").mkdir()
        out.symlink_to(tmp_path / "real")
    elif case == "foreign":
        out.mkdir()
        (out / "thesis.tex").write_text("mine")
    elif case == "parent_file":
        (tmp_path / "p").write_text("x")
        out = tmp_path / "p" / "r"
    else:
        assert _run(out) == 0
        capsys.readouterr()
    before = {p: p.lstat().st_mtime_ns for p in tmp_path.rglob("*")}
    monkeypatch.setattr(Simulation, "__init__", lambda *a, **k: pytest.fail("work started"))
    extra = ("--overwrite",) if case == "foreign" else ()
    assert _run(out, *extra) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    assert {"file": "not a folder", "symlink": "symbolic link", "foreign": "thesis.tex",
            "parent_file": "not a folder", "run": "--overwrite"}[case] in err
    assert {p: p.lstat().st_mtime_ns for p in tmp_path.rglob("*")} == before


def test_read_only_and_full_disk_on_a_real_tmpfs(tmp_path, capsys):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=120k", "tmpfs", str(mnt)],
                      capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        # full: trajectory and metrics fit, the second plot does not
        assert _run(mnt / "r", plots=True) == 1
        err = capsys.readouterr().err
        assert "disk full" in err and "kept in" in err
        where = mnt / "r" if (mnt / "r").exists() else mnt / "r.partial"
        assert json.loads((where / "metrics.json").read_text())["steps"] == 20
        assert Trajectory.load(where / "trajectory.npz").steps == 20
        man = _manifest(where) if (where / "manifest.json").exists() else None
        assert man is None or man["status"] == "partial"
        subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        assert _run(mnt / "s") == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_existing_run_is_refused_and_overwrite_replaces_it_whole(tmp_path, capsys):
    out = tmp_path / "r"
    assert _run(out, steps=10) == 0
    (out / "video.mp4").write_bytes(b"old video")  # as if the first run had one
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / "events.json").unlink()
    (out / "events.json").symlink_to(victim)  # a planted link is removed, never followed
    assert _run(out) == 2
    assert _run(out, "--overwrite") == 0
    assert victim.read_text() == "precious"
    man = _verified(out)
    assert man["steps"] == 20 and "video.mp4" not in man["files"]
    assert not (out / "video.mp4").exists() and not (out / "events.json").is_symlink()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_default_folder_name_is_a_slug():
    assert F.slug("../../etc\nx") == "etc_x"
    assert F.slug("/abs") == "abs" and F.slug("...") == "run"
    assert F.default_run_dir("a/b", "file.py:C", "linear") == Path("runs/a_b-file.py_C-linear")
    assert len(F.slug("x" * 500)) == 80


def test_killed_staging_folder_is_refused_with_the_way_out(tmp_path, capsys):
    out = tmp_path / "r"
    staging = tmp_path / "r.partial"
    staging.mkdir()
    (staging / "run.json").write_text(json.dumps({"n_steps": 20}))
    assert _run(out) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err
    assert _run(out, "--overwrite") == 0 and not staging.exists()


# ----------------------------------------------------------------------------- signals
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143),
                                      (signal.SIGHUP, 129)])
def test_signal_in_the_loop_keeps_a_marked_partial_run(tmp_path, capsys, monkeypatch, sig,
                                                       code):
    _signal_at_step(monkeypatch, 7, sig)
    out = tmp_path / "r"
    assert _run(out, plots=sig == signal.SIGINT) == code
    err = capsys.readouterr().err
    name = signal.Signals(sig).name
    assert f"interrupted ({name}) at control step 7 of 20" in err and "partial" in err
    man = _verified(out)
    assert man["status"] == "partial" and man["termination"] == "interrupted"
    assert man["steps"] == 7 and json.loads((out / "metrics.json").read_text())["steps"] == 7
    assert sig != signal.SIGINT or "top_view.png" in man["files"]
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # handlers restored


def test_signal_during_plots_then_again_during_the_finish(tmp_path, capsys, monkeypatch):
    """A first Ctrl-C in the plots stops them; a second one in the finish waits for it."""
    real_plot, real_finish = RF.plot_run, F.RunFolder.finish

    def plot(*a, **kw):
        os.kill(os.getpid(), signal.SIGINT)
        return real_plot(*a, **kw)

    def finish(self, *a, **kw):
        os.kill(os.getpid(), signal.SIGINT)
        return real_finish(self, *a, **kw)

    monkeypatch.setattr(RF, "plot_run", plot)
    monkeypatch.setattr(F.RunFolder, "finish", finish)
    out = tmp_path / "r"
    assert _run(out, plots=True) == 130
    err = capsys.readouterr().err
    assert "SIGINT: finishing the run folder" in err and "while writing the outputs" in err
    man = _verified(out)
    assert man["status"] == "partial" and man["termination"] == "completed"
    assert man["not_written"] == {"plots": "interrupted by SIGINT"}
    assert json.loads((out / "metrics.json").read_text())["steps"] == 20


@pytest.mark.render
def test_sigint_during_the_video_keeps_metrics_and_no_temp_files(tmp_path, capsys,
                                                                 monkeypatch):
    from mjformation.render.video import VideoRecorder

    real = VideoRecorder.capture
    seen = []

    def capture(self, *a, **kw):
        if self.n_frames == 3:
            seen.append(tempfile.gettempdir())
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, *a, **kw)

    monkeypatch.setattr(VideoRecorder, "capture", capture)
    system_tmp = tmp_path / "system_tmp"  # this process' own: others may share /tmp
    system_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_tmp))
    out = tmp_path / "r"
    assert main(["run", *QUICK[:-1], "--no-plots", "--out", str(out)]) == 130
    assert seen and seen[0].startswith(str(tmp_path / "r.partial"))  # encoder temp: staged
    man = _verified(out)
    assert man["not_written"] == {"video.mp4": "interrupted by SIGINT"}
    assert json.loads((out / "metrics.json").read_text())["termination"] == "completed"
    assert not (out / "video.mp4").exists() and not (out / ".tmp").exists()
    assert tempfile.gettempdir() == str(system_tmp) and list(system_tmp.iterdir()) == []


# ----------------------------------------------------------------------------- medium errors
@pytest.mark.parametrize("what", ["trajectory", "plots", "checkpoint"])
def test_disk_full_mid_write_keeps_the_rest_and_says_so_in_one_line(tmp_path, capsys,
                                                                    monkeypatch, what):
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    def fail(*a, **k):
        raise full

    if what == "plots":
        monkeypatch.setattr(RF, "plot_run", fail)
    elif what == "checkpoint":
        monkeypatch.setattr(F, "save_uncompressed", fail)
    else:
        monkeypatch.setattr(Trajectory, "save", fail)
    out = tmp_path / "r"
    code = _run(out, "--checkpoint-every", "5", plots=what == "plots")
    err = capsys.readouterr().err.strip().splitlines()
    man = _verified(out)
    if what == "checkpoint":  # said once, the run goes on and is complete
        assert code == 0 and len(err) == 1 and "checkpoint not written (disk full" in err[0]
        assert man["status"] == "complete"
        return
    assert code == 1 and len(err) == 1 and "disk full" in err[0] and "kept in" in err[0]
    name = "trajectory.npz" if what == "trajectory" else "plots"
    assert man["status"] == "partial" and name in man["not_written"]
    assert "metrics.json" in man["files"]


# ----------------------------------------------------------------------------- resume
def test_sigkill_then_resume_is_bit_identical(tmp_path, capsys):
    out, ref = tmp_path / "killed", tmp_path / "ref"
    args = ["run", *QUICK, "--out", str(out), "--checkpoint-every", "10", "--no-plots"]
    args[args.index("sim.steps=20")] = "sim.steps=60"
    code = ("import os, signal, sys\n"
            "from mjformation.sim.simulation import Simulation\n"
            "real = Simulation.step\n"
            "def step(self, *a, **k):\n"
            "    if self.current_step == 35:\n"
            "        os.kill(os.getpid(), signal.SIGKILL)\n"
            "    return real(self, *a, **k)\n"
            "Simulation.step = step\n"
            "from mjformation.cli.main import main\n"
            f"sys.exit(main({args!r}))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    staging = tmp_path / "killed.partial"
    assert not out.exists() and Trajectory.load(staging / "checkpoint.npz").steps == 30
    assert _run(out, steps=60) == 2  # a fresh run does not discard it
    assert "--resume" in capsys.readouterr().err
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    assert _run(ref, steps=60) == 0
    man = _verified(out)
    assert man["status"] == "complete" and not staging.exists()
    assert json.loads((out / "run.json").read_text())["resumed_from_step"] == 30
    _same_run(Trajectory.load(out / "trajectory.npz"), Trajectory.load(ref / "trajectory.npz"))
    capsys.readouterr()
    assert main(["run", "--resume", str(out)]) == 2
    assert "nothing to resume: the run is complete" in capsys.readouterr().err


def test_resume_after_ctrl_c_and_refusals_with_reasons(tmp_path, capsys, monkeypatch):
    out, ref = tmp_path / "r", tmp_path / "ref"
    _signal_at_step(monkeypatch, 12, signal.SIGINT)
    assert _run(out) == 130
    monkeypatch.undo()
    # a tampered trajectory is refused, naming the array and the step; the folder is kept
    traj = Trajectory.load(out / "trajectory.npz")
    good = (out / "trajectory.npz").read_bytes()
    traj.positions[5, 0, 0] += 1e-12
    traj.save(out / "trajectory.npz")
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "does not reproduce the checkpoint (positions differs first at step 5)" in err
    assert _manifest(out)["status"] == "partial" and not (tmp_path / "r.partial").exists()
    (out / "trajectory.npz").write_bytes(good)
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    assert _run(ref) == 0
    _same_run(Trajectory.load(out / "trajectory.npz"), Trajectory.load(ref / "trajectory.npz"))
    assert _verified(out)["status"] == "complete"
    # a Python run with a replaced scenario cannot be re-created from its file: said so
    sc = load_scenario("wave_one", ["sim.steps=20"])
    _signal_at_step(monkeypatch, 3, signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run(sc.replace(name="renamed"), plant="linear", out=tmp_path / "py")
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["run", "--resume", str(tmp_path / "py")]) == 2
    assert "is not the scenario the run started with" in capsys.readouterr().err


def test_checkpoints_do_not_change_the_run(tmp_path):
    sc = load_scenario("wave_one", ["sim.steps=20", "sim.plant=linear"])
    a = run(sc, out=tmp_path / "a", checkpoint_every=1).trajectory
    b = run(sc).trajectory
    _same_run(a, b)
    assert np.array_equal(a.positions, b.positions)
