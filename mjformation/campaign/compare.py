"""``mjformation compare``: the thesis' comparison grid, as a campaign.

Grid: trajectory (straight, wave, shifting wave) x obstacle set (none, one, many) x controller
row (LQR without obstacles only, CLF-CBF, MPC h=1, MPC h=10) = 30 runs, plus, in the default
preset, the 3-D scenario.

* ``thesis``: the thesis-faithful variants on the linear plant, started as the thesis did
  (CLF and MPC at the origin, LQR from a uniform random state in [0, 1)); the table puts the
  thesis' own numbers beside ours with our/their ratios.
* ``default``: the default controllers on the MuJoCo plant from a safe start (agents on a
  circle of radius 2), plus ``helix_3d``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjformation.campaign.grid import resolve_scenario
from mjformation.campaign.spec import RunSpec
from mjformation.campaign.tables import bar_charts, flatten, format_cell, write_tables
from mjformation.campaign.thesis_results import RANDOM_ROWS, THESIS, THESIS_TEXT_DRAWS
from mjformation.metrics import STATUSES

TRAJECTORIES = ("straight", "wave", "shifting_wave")
OBSTACLE_SETS = ("none", "one", "many")
ROWS = ("LQR", "CLF-CBF", "MPC h=1", "MPC h=10")

# row -> (controller name, overrides) per preset
_THESIS_ROWS: dict[str, tuple[str, tuple[str, ...]]] = {
    "LQR": ("lqr_thesis", ("agents.initial.kind=random", "agents.initial.low=0",
                    "agents.initial.high=1", "agents.initial.random_velocities=true",
                    "agents.initial.allow_overlap=true")),
    "CLF-CBF": ("clf_cbf_thesis", ("agents.initial.kind=origin",)),
    "MPC h=1": ("mpc_thesis", ("agents.initial.kind=origin", "mpc_thesis.horizon=1")),
    "MPC h=10": ("mpc_thesis", ("agents.initial.kind=origin", "mpc_thesis.horizon=10")),
}
_DEFAULT_ROWS: dict[str, tuple[str, tuple[str, ...]]] = {
    "LQR": ("lqr", ()),
    "CLF-CBF": ("clf_cbf", ()),
    "MPC h=1": ("mpc", ("mpc.horizon=1",)),
    "MPC h=10": ("mpc", ("mpc.horizon=10",)),
}
PRESETS = ("thesis", "default")

# Per-row deviations of the thesis preset from the spec, each with the evidence for it
# (docs/thesis.md, "Reproducing the published numbers"), keyed by (trajectory, obstacles, row)
# like the specs' tags (THESIS and THESIS_TEXT_DRAWS: (obstacles, trajectory, row)):
# * wave / none / LQR: the stored result (169.70 / 40.30) is reproduced by a wave of amplitude
#   0.4 (169.82 / 40.73), not the spec's 0.6 (220.5 / 49.7, which the CLF and MPC wave rows
#   match exactly): that run used another version of wave_5_200_8 (amplitude scan);
# * wave / many / MPC h=10: the stored result (211.82 / 234.98) is reproduced by an obstacle
#   margin of 2 (211.70 / 234.2, 8 seeds), not the spec's 1 (208.9 / 217.2: 15 of our seed
#   standard deviations off in energy, and the distance, which the noise moves by ~0.02, 1.4 %
#   off). The thesis' code and the other h = 10 obstacle rows (within 1 % at margin 1) leave
#   no other reading (margin scan and the hypotheses tried).
THESIS_ROW_OVERRIDES: dict[tuple[str, str, str], tuple[tuple[str, ...], str]] = {
    ("wave", "none", "LQR"): (("reference.amplitude=0.4",),
                              "wave amplitude 0.4: the thesis' LQR wave result matches it, "
                              "not 0.6"),
    ("wave", "many", "MPC h=10"): (("mpc_thesis.margin=2",),
                                   "obstacle margin 2: the thesis' stored run matches it, "
                                   "not 1 (margin 1: 208.9 / 217.2)"),
}


def compare_specs(preset: str, trajectories: Sequence[str] = TRAJECTORIES,
                  obstacle_sets: Sequence[str] = OBSTACLE_SETS, rows: Sequence[str] = ROWS,
                  plant: str | None = None, video: bool = False,
                  extra_overrides: Sequence[str] = (), seeds: int = 1) -> list[RunSpec]:
    """The run specs of a compare preset (optionally restricted).

    ``seeds``: runs per random row of the thesis preset (LQR's random start, MPC's velocity
    noise), seeds 0..seeds-1; the table reports their mean and standard deviation.
    """
    table = _THESIS_ROWS if preset == "thesis" else _DEFAULT_ROWS
    plant = plant or ("linear" if preset == "thesis" else "mujoco")
    specs = []
    for traj in trajectories:
        for obs in obstacle_sets:
            for row in rows:
                if row == "LQR" and obs != "none":
                    continue  # LQR ignores obstacles: the thesis runs it without them
                ctrl, ov = table[row]
                scenario = resolve_scenario(f"{traj}_{obs}")
                tags = {"trajectory": traj, "obstacles": obs, "row": row, "preset": preset}
                if preset == "thesis" and (traj, obs, row) in THESIS_ROW_OVERRIDES:
                    extra, note = THESIS_ROW_OVERRIDES[(traj, obs, row)]
                    ov = tuple(ov) + extra
                    tags["note"] = note
                n_seeds = seeds if (preset == "thesis" and row in RANDOM_ROWS) else 1
                for seed in range(n_seeds):
                    specs.append(RunSpec(scenario=scenario, overrides=tuple(ov) + tuple(
                        extra_overrides), controller=ctrl, plant=plant, seed=seed,
                        video=video and seed == 0, label=f"{traj}/{obs}/{row}",
                        tags={**tags, "seed": seed}))
    if preset == "default" and tuple(trajectories) == TRAJECTORIES:
        for row in ("CLF-CBF", "MPC h=10"):
            ctrl, ov = _DEFAULT_ROWS[row]
            specs.append(RunSpec(scenario=resolve_scenario("helix_3d"), overrides=tuple(ov)
                                 + tuple(extra_overrides), controller=ctrl, plant=plant, seed=0,
                                 video=video, label=f"helix_3d/{row}",
                                 tags={"trajectory": "helix_3d", "obstacles": "spheres+boxes",
                                       "row": row, "preset": preset}))
    return specs


AGGREGATED = ("time_s", "formation_error_mean", "formation_error_final", "distance", "energy",
              "min_obstacle_clearance", "min_agent_distance", "contacts_agent_obstacle",
              "contacts_agent_agent", "controller_median_ms", "fallbacks", "relaxed")


def aggregate_seeds(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (trajectory, obstacles, row): the mean over its seeds (``n_seeds``, with
    ``distance_std``, ``energy_std`` and ``formation_error_mean_std``); time is the median;
    clearances the minimum; contacts the maximum; status the worst over the seeds (``ok``
    only if every seed's is)."""

    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r.get("trajectory"), r.get("obstacles"), r.get("row")), []).append(r)
    out = []
    for members in groups.values():
        agg = dict(members[0])
        agg.pop("seed", None)
        agg["n_seeds"] = len(members)
        # the worst outcome over the seeds
        agg["status"] = min((m.get("status") or "failed" for m in members),
                            key=lambda s: STATUSES.index(s) if s in STATUSES else 0)
        for col in AGGREGATED:
            vals = [m.get(col) for m in members if m.get(col) is not None]
            if not vals:
                continue
            if col == "time_s":
                agg[col] = float(np.median(vals))
            elif col.startswith("min_"):
                agg[col] = float(min(vals))
            elif col.startswith("contacts") or col in ("fallbacks", "relaxed"):
                agg[col] = max(vals)
            else:
                agg[col] = float(np.mean(vals))
        for col in ("distance", "energy", "formation_error_mean"):
            vals = [m.get(col) for m in members if m.get(col) is not None]
            agg[f"{col}_std"] = float(np.std(vals)) if len(vals) > 1 else 0.0
        out.append(agg)
    return out


def add_thesis_columns(rows: list[dict[str, Any]]) -> None:
    """Put the thesis' time / distance / energy and our/their ratios beside each row."""
    for r in rows:
        ref = THESIS.get((r.get("obstacles"), r.get("trajectory"), r.get("row")))
        if ref is None:
            continue
        t, dist, energy = ref
        r["thesis_time_s"], r["thesis_distance"], r["thesis_energy"] = t, dist, energy
        if r.get("distance") is not None:
            r["distance_ratio"] = r["distance"] / dist
            r["energy_ratio"] = r["energy"] / energy
            r["speedup"] = t / r["time_s"] if r.get("time_s") else None
            if r.get("n_seeds", 1) > 1 and r.get("energy_std"):
                # how many of our seed-to-seed standard deviations the thesis' one draw is off
                r["thesis_energy_z"] = (energy - r["energy"]) / r["energy_std"]
            text = THESIS_TEXT_DRAWS.get((r.get("obstacles"), r.get("trajectory"), r.get("row")))
            if text is not None:
                sec, d2, e2 = text
                note = (f"the thesis text ({sec}) prints another draw of this row, {d2} / "
                        f"{e2}: ours / it {r['distance'] / d2:.3f} / {r['energy'] / e2:.3f}")
                r["note"] = "; ".join(x for x in (r.get("note"), note) if x)
            tol = 0.10 if r["row"] in RANDOM_ROWS else 0.05
            r["tolerance"] = tol
            r["within_tolerance"] = bool(abs(r["distance_ratio"] - 1) <= tol
                                         and abs(r["energy_ratio"] - 1) <= tol)


TABLE_COLUMNS = ("trajectory", "obstacles", "row", "status", "time_s", "formation_error_mean",
                 "distance", "energy", "min_obstacle_clearance", "min_agent_distance",
                 "contacts_agent_obstacle", "contacts_agent_agent", "controller_median_ms",
                 "fallbacks")
THESIS_COLUMNS = ("trajectory", "obstacles", "row", "n_seeds", "status", "time_s",
                  "thesis_time_s", "speedup", "distance", "distance_std", "thesis_distance",
                  "distance_ratio", "energy", "energy_std", "thesis_energy", "energy_ratio",
                  "thesis_energy_z", "within_tolerance", "formation_error_mean",
                  "min_obstacle_clearance", "note")


# the columns ``compare`` prints (the files keep every column): fits 100 terminal columns
TERMINAL_COLUMNS = (("trajectory", "trajectory", 13), ("obstacles", "obstacles", 13),
                    ("row", "row", 8), ("status", "status", 15), ("time_s", "time s", 7),
                    ("formation_error_mean", "form. err", 9), ("energy", "energy", 9),
                    ("min_obstacle_clearance", "clearance", 9))

LEGEND = """
Legend:

* `status`: the run's outcome (the worst over a row's seeds): ok, contact (an agent touched an
  obstacle or another agent), stalled, solver-fallback (a step fell back from its solver),
  failed.
* `time_s`: wall time of the simulation (the median over the seeds), without the one-time
  compilation of the numba QP kernel: each worker compiles it before its first timed run
  (`kernel_warmup_s` in that run's record).
* LQR rows exist only for obstacles `none`: LQR ignores obstacles, and the thesis ran it
  without them.
"""
THESIS_LEGEND = LEGEND + """* `thesis_*`: the thesis' own stored result of the row;
  `*_ratio`: ours / the thesis'.
* `thesis_energy_z`: (thesis energy - our mean energy) / our seed-to-seed standard deviation:
  how many of our standard deviations the thesis' single random draw is off (seeded rows only).
* `within_tolerance`: both ratios (distance, energy) within 1 +- `tolerance`: 10 % for the rows
  that were random in the thesis (LQR's random start, MPC's velocity noise), 5 % for CLF-CBF.
"""


def sorted_rows(records: list[dict[str, Any]], preset: str) -> list[dict[str, Any]]:
    """The table rows of a compare: one per (trajectory, obstacles, row), in grid order."""
    rows = aggregate_seeds([flatten(r) for r in records])
    order = {(t, o, w): i for i, (t, o, w) in enumerate(
        (t, o, w) for t in TRAJECTORIES + ("helix_3d",) for o in OBSTACLE_SETS +
        ("spheres+boxes",) for w in ROWS)}
    rows.sort(key=lambda r: order.get((r.get("trajectory"), r.get("obstacles"), r.get("row")),
                                      1 << 30))
    if preset == "thesis":
        add_thesis_columns(rows)
    return rows


def terminal_table(rows: Sequence[dict[str, Any]]) -> str:
    """The compact table ``compare`` prints (at most 100 characters a line)."""
    def cell(v: Any, width: int) -> str:
        text = f"{v:.3g}" if isinstance(v, float) else format_cell(v)
        return text if len(text) <= width else text[: width - 1] + "~"

    lines = [" ".join(h.ljust(w) for _, h, w in TERMINAL_COLUMNS).rstrip()]
    lines.append(" ".join("-" * w for _, _, w in TERMINAL_COLUMNS))
    for r in rows:
        lines.append(" ".join(cell(r.get(c), w).ljust(w) if i < 4 else
                              cell(r.get(c), w).rjust(w)
                              for i, (c, _, w) in enumerate(TERMINAL_COLUMNS)).rstrip())
    return "\n".join(lines) + "\n"


_CHARTS = (("time_s", "time [s]", "wall time per run (median over seeds, compilation excluded)"),
           ("formation_error_mean", "mean formation error",
            "mean formation (slot-tracking) error"),
           ("distance", "units travelled",
            "distance travelled (sum over steps of the team's step length)"),
           ("energy", "energy", "control energy (sum over steps of the command norm)"))


def write_compare(records: list[dict[str, Any]], out: Path, preset: str) -> list[Path]:
    rows = sorted_rows(records, preset)
    cols = THESIS_COLUMNS if preset == "thesis" else TABLE_COLUMNS
    files = write_tables(rows, out, cols, title=f"mjformation compare --preset {preset}",
                         legend=THESIS_LEGEND if preset == "thesis" else LEGEND)
    for obs in OBSTACLE_SETS:
        sub = [r for r in rows if r.get("obstacles") == obs and r.get("status") != "failed"]
        if sub:
            seeded = max(int(r.get("n_seeds") or 1) for r in sub)
            spread = f"; mean ± std over {seeded} seeds" if seeded > 1 else ""
            files += bar_charts(sub, out, "trajectory", "row",
                                [(m, label) for m, label, _ in _CHARTS],
                                prefix=f"bars_{obs}",
                                titles={m: f"{t}, obstacles: {obs}{spread}"
                                        for m, _, t in _CHARTS})
    return files
