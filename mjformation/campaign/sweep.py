"""``mjformation sweep``: a grid over scenario keys, with the chosen metric per point as a
table and a heat map (two keys) or curves (one key, or more keys: one curve per combination of
the others). The paper's Fig. 5 is ``--grid hinf.rho=... --grid hinf.delta=...`` on the
H-infinity index."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from mjformation.campaign.tables import flatten, lookup, save_figure, write_tables


def write_sweep(records: list[dict[str, Any]], grid: dict[str, list[Any]], metric: str,
                out: Path, title: str = "", default: str = "hinf_index") -> list[Path]:
    """results.{csv,json,md} for the sweep's default metric (``default``: hinf_index for
    H-infinity, else formation_error.mean, see :mod:`.metric_names`), results_<metric>.* for
    another one (so a
    ``--resume --metric`` pass over the same folder adds a table instead of replacing it),
    and the heat map / curves ``sweep_<metric>.png``. The shape error (centroids removed) is
    the formation column: with a drift-driven group motion the slot-tracking error measures
    where the group went, not its shape."""
    rows = []
    for rec in records:
        row = flatten(rec, extra=[metric])
        row[metric] = lookup(rec.get("metrics"), metric)
        rows.append(row)
    keys = list(grid)
    cols = keys + ["status", metric, "shape_error_mean", "min_obstacle_clearance",
                   "contacts_agent_obstacle"]
    stem = "results" if metric == default else f"results_{metric.replace('.', '_')}"
    files = write_tables(rows, out, cols, title=title or f"sweep of {metric}", stem=stem)
    files += plot_sweep(rows, grid, metric, out)
    return files


#: units of the metrics a sweep plots most (metrics.json's own definitions, docs/scenario.md)
METRIC_UNITS = {"formation_error": "units", "shape_error": "units", "distance": "units",
                "min_obstacle_clearance": "units", "min_agent_distance": "units",
                "energy": "input units x steps", "hinf_index": "dimensionless",
                "rho_min": "dimensionless", "time_s": "s", "wall_time_s": "s"}


def metric_label(metric: str) -> str:
    """``metric [unit]`` where the unit is known, else the metric's name."""
    unit = METRIC_UNITS.get(metric.split(".")[0])
    return f"{metric} [{unit}]" if unit else metric


def plot_sweep(rows: Sequence[dict[str, Any]], grid: dict[str, list[Any]], metric: str,
               out: Path) -> list[Path]:
    keys = list(grid)
    label = metric_label(metric)

    def value(**coords):
        for r in rows:
            if all(r.get(k) == v for k, v in coords.items()):
                v = r.get(metric)
                return np.nan if v is None else float(v)
        return np.nan

    path = out / f"sweep_{metric.replace('.', '_')}.png"
    if len(keys) == 2:
        a, b = keys
        Z = np.array([[value(**{a: va, b: vb}) for va in grid[a]] for vb in grid[b]])
        fig = Figure(figsize=(10, 4))
        ax, ax2 = fig.subplots(1, 2)
        im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(grid[a])), [str(v) for v in grid[a]])
        ax.set_yticks(range(len(grid[b])), [str(v) for v in grid[b]])
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        for i in range(Z.shape[0]):
            for j in range(Z.shape[1]):
                ax.text(j, i, f"{Z[i, j]:.3g}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax, label=label)
        ax.set_title(f"{label} per ({a}, {b})", fontsize=9)
        for i, vb in enumerate(grid[b]):
            ax2.plot([float(v) for v in grid[a]], Z[i], "o-", label=f"{b}={vb}")
        ax2.set_xlabel(a)
        ax2.set_ylabel(label)
        ax2.set_title(f"{label} against {a}, one curve per {b}", fontsize=9)
        ax2.legend(fontsize=8)
        ax2.grid(alpha=0.3)
    else:
        fig = Figure(figsize=(6, 4))
        ax2 = fig.subplots()
        a = keys[0]
        others = keys[1:]
        for combo in itertools.product(*(grid[k] for k in others)):
            fixed = dict(zip(others, combo))
            ys = [value(**{a: va}, **fixed) for va in grid[a]]
            lab = ", ".join(f"{k}={v}" for k, v in fixed.items()) or metric
            try:
                xs = [float(v) for v in grid[a]]
            except (TypeError, ValueError):
                xs = list(range(len(grid[a])))
            ax2.plot(xs, ys, "o-", label=lab)
        ax2.set_xlabel(a)
        ax2.set_ylabel(label)
        ax2.set_title(f"sweep: {label} against {a}", fontsize=9)
        ax2.legend(fontsize=8)
        ax2.grid(alpha=0.3)
    fig.tight_layout()
    return [save_figure(fig, path)]
