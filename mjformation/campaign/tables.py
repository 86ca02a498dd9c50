"""Results tables and charts of a campaign: results.csv, results.json, results.md, PNG bars.

Rows are records flattened to the columns readers compare (tags first, then metrics). Every
file is written through :mod:`.files` (atomically, never through a symlink).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from mjformation.campaign.files import make_dir, write_bytes, write_text

METRIC_COLUMNS = (
    ("time_s", lambda m: m["wall_time_s"]),
    ("formation_error_mean", lambda m: m["formation_error"]["mean"]),
    ("formation_error_final", lambda m: m["formation_error"]["final"]),
    ("shape_error_mean", lambda m: m["shape_error"]["mean"]),
    ("distance", lambda m: m["distance"]),
    ("energy", lambda m: m["energy"]),
    ("path_length_sum", lambda m: sum(m["path_length"])),
    ("min_obstacle_clearance", lambda m: m["min_obstacle_clearance"]),
    ("min_agent_distance", lambda m: m["min_agent_distance"]),
    ("contacts_agent_obstacle", lambda m: m["contacts"]["agent_obstacle"]),
    ("contacts_agent_agent", lambda m: m["contacts"]["agent_agent"]),
    ("controller_median_ms", lambda m: m["controller_time"]["median_s"] * 1e3),
    ("fallbacks", lambda m: m["solver"]["fallbacks"]),
    ("relaxed", lambda m: m["solver"].get("relaxed", 0)),
    ("max_slack", lambda m: m["solver"]["max_slack"]),
    ("hinf_index", lambda m: m.get("hinf_index")),
    ("rho_min", lambda m: m.get("rho_min")),
)


def flatten(record: dict[str, Any], extra: Iterable[str] = ()) -> dict[str, Any]:
    """One table row of a record: key, label, tags, status, metric columns."""
    spec = record["spec"]
    row: dict[str, Any] = {"key": record["key"], "label": spec.get("label", "")}
    row.update(spec.get("tags", {}))
    row["controller"] = row.get("controller") or spec.get("controller") or \
        record.get("metrics", {}).get("controller", "")
    row["plant"] = spec.get("plant") or record.get("metrics", {}).get("plant", "")
    m = record.get("metrics")
    # the run's outcome (ok, contact, stalled, solver-fallback, failed), not only whether it ran
    row["status"] = (m or {}).get("status", "ok") if record.get("status") == "ok" else "failed"
    for name, get in METRIC_COLUMNS:
        try:
            row[name] = get(m) if m else None
        except (KeyError, TypeError):
            row[name] = None
    for path in extra:
        row[path] = lookup(m, path) if m else None
    row["error"] = record.get("error", "")
    return row


def lookup(d: Any, path: str) -> Any:
    for part in path.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.4g}"
    # a cell stays one cell: no line breaks or column separators from labels and errors
    return " ".join(str(v).split()).replace("|", "\\|")


format_cell = _fmt  # one table cell as text


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_tables(rows: Sequence[dict[str, Any]], out: Path, columns: Sequence[str],
                 title: str = "", stem: str = "results", legend: str = "") -> list[Path]:
    """<stem>.csv (all columns), <stem>.json, <stem>.md (``columns``, then ``legend``)."""
    make_dir(out)
    all_cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in all_cols:
                all_cols.append(k)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=all_cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k) for k in all_cols})
    write_text(out / f"{stem}.csv", buf.getvalue())
    write_text(out / f"{stem}.json", json.dumps(list(rows), indent=1, default=str))
    md = (f"# {title}\n\n" if title else "") + markdown_table(rows, columns) + legend
    write_text(out / f"{stem}.md", md)
    return [out / f"{stem}.csv", out / f"{stem}.json", out / f"{stem}.md"]


def bar_charts(rows: Sequence[dict[str, Any]], out: Path, group: str, series: str,
               metrics: Sequence[tuple[str, str]], prefix: str = "bars",
               titles: dict[str, str] | None = None) -> list[Path]:
    """One PNG per metric: bars of ``metric`` per ``group`` value, one bar per ``series`` value
    (the thesis' Figures 4.13-4.16 are group = trajectory, series = controller), titled
    ``titles[metric]``; a row's ``<metric>_std`` (its seeds' spread) is drawn as an error bar."""
    groups = list(dict.fromkeys(str(r.get(group)) for r in rows))
    names = list(dict.fromkeys(str(r.get(series)) for r in rows))
    files = []
    width = 0.8 / max(len(names), 1)
    for metric, label in metrics:
        fig = Figure(figsize=(7, 3.6))
        ax = fig.subplots()
        for j, s in enumerate(names):
            vals, errs = [], []
            for g in groups:
                hit = [r for r in rows if str(r.get(group)) == g and str(r.get(series)) == s]
                v = hit[0].get(metric) if hit else None
                e = hit[0].get(f"{metric}_std") if hit else None
                vals.append(np.nan if v is None else float(v))
                errs.append(0.0 if e is None else float(e))
            ax.bar(np.arange(len(groups)) + (j - (len(names) - 1) / 2) * width, vals, width,
                   label=s, yerr=errs if any(errs) else None, capsize=3)
        ax.set_xticks(np.arange(len(groups)), groups)
        ax.set_ylabel(label)
        ax.set_title((titles or {}).get(metric, label), fontsize=9)
        ax.legend(fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        files.append(save_figure(fig, out / f"{prefix}_{metric}.png"))
    return files


def save_figure(fig: Figure, path: Path, dpi: int = 110) -> Path:
    """A PNG of ``fig`` at ``path``, written like every campaign file."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return write_bytes(path, buf.getvalue())
