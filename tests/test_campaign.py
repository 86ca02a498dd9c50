"""Campaigns: identical results on every executor, resume after a kill, failures recorded."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from mjformation.campaign.compare import compare_specs, sorted_rows, terminal_table
from mjformation.campaign.grid import grid_specs, load_campaign, parse_grid_args
from mjformation.campaign.metric_names import (
    BASE_PREFIXES,
    default_metric,
    has_metric,
    metric_names,
)
from mjformation.campaign.runner import run_campaign
from mjformation.campaign.spec import RunSpec, derive_seed
from mjformation.campaign.sweep import write_sweep
from mjformation.campaign.worker import TIMING_KEYS
from mjformation.cli.main import main
from mjformation.core.errors import ScenarioError

from .conftest import ROOT, SCENES


def comparable(record):
    """The parts of a record that must not depend on the executor."""
    m = {k: v for k, v in record["metrics"].items() if k not in TIMING_KEYS}
    return record["key"], record["status"], record["trajectory_sha256"], json.dumps(m,
                                                                                   sort_keys=True)


def thesis_grid():
    specs = compare_specs("thesis")
    assert len(specs) == 30
    # keep the suite fast: the full grid, 60 steps each
    return [RunSpec(**{**s.__dict__, "overrides": s.overrides + ("sim.steps=60",)})
            for s in specs]


def test_spec_key_is_stable_and_content_based(tmp_path):
    a = RunSpec(scenario=str(SCENES / "wave_one.yaml"), overrides=("sim.steps=5",),
                controller="lqr")
    b = RunSpec(scenario=str(SCENES / "wave_one.yaml"), overrides=("sim.steps=5",),
                controller="lqr", label="another label")
    assert a.key == b.key  # labels do not change results
    copy = tmp_path / "copy.yaml"
    copy.write_text((SCENES / "wave_one.yaml").read_text())
    assert RunSpec(scenario=str(copy), overrides=("sim.steps=5",), controller="lqr").key == a.key
    assert RunSpec(scenario=str(copy), overrides=("sim.steps=6",), controller="lqr").key != a.key
    assert derive_seed(0, a.key) == derive_seed(0, a.key) != derive_seed(1, a.key)


@pytest.mark.ray
def test_thesis_grid_identical_on_serial_local_ray(tmp_path):
    specs = thesis_grid()
    serial = run_campaign(specs, tmp_path / "serial", "serial", progress=False)
    local = run_campaign(specs, tmp_path / "local", "local", workers=2, progress=False)
    assert not serial.failures, [r.get("error") for r in serial.failures]
    ref = [comparable(r) for r in serial.records]
    assert [comparable(r) for r in local.records] == ref
    pytest.importorskip("ray")
    ray_res = run_campaign(specs, tmp_path / "ray", "ray", workers=2, progress=False)
    assert [comparable(r) for r in ray_res.records] == ref


def test_killed_campaign_resumes_without_rerunning(tmp_path):
    grid = {"sim.seed": list(range(8)), "lqr.q": [1.0, 10.0]}
    campaign = tmp_path / "c.yaml"
    campaign.write_text(json.dumps({"base": str(SCENES / "wave_many.yaml"), "seed": 3,
                                    "controllers": ["lqr"], "plants": ["mujoco"],
                                    "grid": grid}))
    out = tmp_path / "killed"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen([sys.executable, "-m", "mjformation.cli", "campaign", str(campaign),
                             "--out", str(out), "--executor", "local", "--workers", "2",
                             "--quiet"], cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    records = out / "records"
    deadline = time.time() + 120
    while time.time() < deadline:
        if records.is_dir() and len(list(records.glob("*.json"))) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole campaign, workers included
    proc.wait()
    before = {p.name: p.read_bytes() for p in records.glob("[!.]*.json")}
    assert 3 <= len(before) < 16, len(before)
    for text in before.values():
        json.loads(text)  # every record present is complete
    _, specs = load_campaign(campaign)
    resumed = run_campaign(specs, out, "local", workers=2, resume=True, campaign_seed=3,
                           progress=False)
    assert resumed.ran == 16 - len(before) and resumed.skipped == len(before)
    for name, text in before.items():  # finished runs were not touched
        assert (records / name).read_bytes() == text
    fresh = run_campaign(specs, tmp_path / "fresh", "serial", campaign_seed=3, progress=False)
    assert [comparable(r) for r in resumed.records] == [comparable(r) for r in fresh.records]


def test_failing_run_is_recorded_and_others_complete(tmp_path):
    good = RunSpec(scenario=str(SCENES / "wave_one.yaml"), overrides=("sim.steps=10",),
                   controller="lqr", plant="linear", label="good")
    # hinf drives single integrators: on double-integrator agents the run raises at start
    bad = RunSpec(scenario=str(SCENES / "wave_one.yaml"), overrides=("sim.steps=10",),
                  controller="hinf", plant="linear", label="bad")
    res = run_campaign([bad, good], tmp_path / "c", "local", workers=2, progress=False)
    status = {r["spec"]["label"]: r["status"] for r in res.records}
    assert status == {"bad": "failed", "good": "ok"}
    assert "single_integrator" in res.failures[0]["error"]


def test_fresh_folder_required_without_resume(tmp_path):
    spec = RunSpec(scenario=str(SCENES / "wave_one.yaml"), overrides=("sim.steps=5",),
                   controller="lqr", plant="linear")
    run_campaign([spec], tmp_path, "serial", progress=False)
    with pytest.raises(ScenarioError, match="--resume"):
        run_campaign([spec], tmp_path, "serial", progress=False)
    again = run_campaign([spec], tmp_path, "serial", resume=True, progress=False)
    assert again.ran == 0 and again.skipped == 1


def test_grid_args_and_specs():
    grid = parse_grid_args(["hinf.rho=0.1,0.3", "hinf.delta=1,2,3"])
    assert grid == {"hinf.rho": [0.1, 0.3], "hinf.delta": [1, 2, 3]}
    specs = grid_specs(str(SCENES / "wave_one.yaml"), grid)
    assert len(specs) == 6 and len({s.key for s in specs}) == 6
    with pytest.raises(ScenarioError):
        parse_grid_args(["hinf.rho"])


def test_sweep_tables_per_metric_do_not_overwrite_each_other(tmp_path):
    """``sweep --resume --metric X`` over a folder adds results_X.* next to results.*."""

    def record(rho, index, applied):
        return {"key": f"k{rho}", "status": "ok",
                "spec": {"label": f"rho={rho}", "tags": {"hinf.rho": rho}},
                "metrics": {"hinf_index": index, "hinf": {"index_applied": applied},
                            "shape_error": {"mean": 0.0}, "min_obstacle_clearance": 0.3,
                            "contacts": {"agent_obstacle": 0, "agent_agent": 0}}}

    recs = [record(0.1, 1e-6, 5e-5), record(1.0, 2e-5, 3e-5)]
    grid = {"hinf.rho": [0.1, 1.0]}
    write_sweep(recs, grid, "hinf_index", tmp_path)
    first = (tmp_path / "results.md").read_text()
    files = write_sweep(recs, grid, "hinf.index_applied", tmp_path)
    assert (tmp_path / "results.md").read_text() == first  # untouched
    assert tmp_path / "results_hinf_index_applied.md" in files
    table = (tmp_path / "results_hinf_index_applied.md").read_text()
    assert "hinf.index_applied" in table and "3e-05" in table and "shape_error_mean" in table
    assert (tmp_path / "sweep_hinf_index_applied.png").exists()


def test_thesis_row_overrides_and_the_text_draw():
    """The two per-row deviations (docs/thesis.md) land on their rows only: wave amplitude
    0.4 on wave / LQR, margin 2 on wave / many / MPC h=10 (not on its wave / one or shifting
    wave twins); the thesis text's second wave / many / MPC h=1 draw is put beside that row."""
    from mjformation.campaign.compare import add_thesis_columns

    marked = {(s.tags["trajectory"], s.tags["obstacles"], s.tags["row"]): s.overrides
              for s in compare_specs("thesis") if "note" in s.tags}
    assert set(marked) == {("wave", "none", "LQR"), ("wave", "many", "MPC h=10")}
    assert "mpc_thesis.margin=2" in marked[("wave", "many", "MPC h=10")]
    assert "reference.amplitude=0.4" in marked[("wave", "none", "LQR")]
    rows = [{"trajectory": "wave", "obstacles": "many", "row": "MPC h=1", "distance": 162.34,
             "energy": 178.106, "time_s": 0.05},
            {"trajectory": "wave", "obstacles": "one", "row": "MPC h=1", "distance": 165.0,
             "energy": 140.0, "time_s": 0.05}]
    add_thesis_columns(rows)
    assert "187.48" in rows[0]["note"] and "1.000 / 0.950" in rows[0]["note"]
    assert rows[0]["energy_ratio"] == pytest.approx(178.106 / 209.53)  # the stored draw
    assert "note" not in rows[1]


SHORT = ["--set", "sim.steps=5", "--executor", "serial", "--quiet"]


def _numeric_leaves(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _numeric_leaves(v, f"{prefix}{k}.")
        elif v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            yield f"{prefix}{k}"


@pytest.mark.parametrize("scene, controller, extra", [
    ("wave_none", "lqr", []), ("wave_none", "lqr", ["--safety", "cbf"]),
    ("hinf_sweep", "hinf", [])])
def test_sweep_default_metric_and_the_metric_list_match_metrics_json(tmp_path, capsys, scene,
                                                                     controller, extra):
    """The default metric fits the controller (no failing hinf_index on an LQR sweep), the
    files are named after it, and the known metric names are exactly metrics.json's."""
    out = tmp_path / "s"
    assert main(["sweep", scene, "--grid", "sim.seed=1,2", "--out", str(out), *SHORT,
                 *extra]) == 0
    metric = default_metric([controller])
    assert metric == ("hinf_index" if controller == "hinf" else "formation_error.mean")
    assert (out / "results.md").is_file()
    assert (out / f"sweep_{metric.replace('.', '_')}.png").is_file()
    assert metric in capsys.readouterr().out
    rec = json.loads(next((out / "records").glob("*.json")).read_text())
    leaves = {p for p in _numeric_leaves(rec["metrics"])
              if not any(p.startswith(b) for b in BASE_PREFIXES)}
    assert leaves == set(metric_names(controller, safety=bool(extra)))


@pytest.mark.parametrize("metric", ["hinf_index", "formation_eror.mean", "energy.mean"])
def test_sweep_refuses_a_metric_before_any_run(tmp_path, capsys, metric):
    """A metric the controller's metrics.json will not have: one line, exit 2, nothing run
    or written (so no file is named after a typo)."""
    out = tmp_path / "s"
    code = main(["sweep", "wave_none", "--grid", "sim.seed=1,2", "--metric", metric,
                 "--out", str(out), *SHORT])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and metric in err
    assert not out.exists()
    assert has_metric("solver.status_counts.analytic", "lqr")
    assert has_metric("hinf.index_applied", "hinf") and not has_metric("hinf_index", "lqr")


def test_compare_prints_a_compact_table_and_explains_the_files(tmp_path, capsys):
    """compare's terminal table fits 100 columns; results.md keeps every column plus a legend
    (thesis_energy_z, within_tolerance, the LQR rows); the first run of a worker reports
    the kernel warm-up apart from its time."""
    out = tmp_path / "c"
    assert main(["compare", "--trajectories", "wave", "--obstacles", "none", "one",
                 "--seeds", "2", "--out", str(out), *SHORT]) == 0
    printed = capsys.readouterr().out
    table = printed.split("\n\n")[0]
    assert "status" in table and "clearance" in table and "thesis_energy_z" not in table
    assert max(len(line) for line in table.splitlines()) <= 100
    assert len(table.splitlines()) == 2 + 4 + 3  # header, rule, one line per table row
    md = (out / "results.md").read_text()
    for word in ("thesis_energy_z", "within_tolerance", "LQR rows exist only for obstacles",
                 "compilation"):
        assert word in md
    records = [json.loads(p.read_text()) for p in (out / "records").glob("*.json")]
    assert sum("kernel_warmup_s" in r for r in records) <= 1
    rows = sorted_rows(records, "thesis")
    assert all(r["obstacles"] == "none" for r in rows if r["row"] == "LQR")
    assert any(r.get("energy_std") for r in rows)  # seeded rows: error bars in the charts
    assert (out / "bars_none_energy.png").is_file()
    wide = [{"trajectory": "shifting_wave" * 3, "obstacles": "spheres+boxes", "row": "MPC h=10",
             "status": "solver-fallback", "time_s": 123456.789, "formation_error_mean": 1e-9,
             "energy": -12345678.9, "min_obstacle_clearance": None}]
    assert max(len(line) for line in terminal_table(wide).splitlines()) <= 100


def test_sweep_plot_labels_carry_the_metric_unit():
    from mjformation.campaign.sweep import metric_label

    assert metric_label("formation_error.mean") == "formation_error.mean [units]"
    assert metric_label("hinf_index") == "hinf_index [dimensionless]"
    assert metric_label("solver.relaxed") == "solver.relaxed"
