"""Matplotlib plots of a run: the top view of the paths and the metrics over time.

Drawn on Agg ``Figure`` objects directly (no pyplot, so no global backend switch or state and
safe in worker processes). The trajectory ``traj`` is anything with numpy attributes
``t`` (T+1,), ``positions`` (T+1, N, d), ``velocities`` (T+1, N, d), ``ref_positions``
(T+1, N, d), ``centre`` (T+1, d) and ``commands`` (T, N, d).

Metrics (the thesis' definitions, P selecting stacked positions):

    formation error     e_t = || P (x_t - r_t) ||_2                (one norm over all agents)
    cumulative energy   E_t = sum_{s < t} || u_s ||_2              (stacked input, not squared)
    cumulative distance D_t = sum_{s < t} || P (x_{s+1} - x_s) ||_2 (stacked; the sum of the
                        per-agent path lengths is drawn dashed beside it)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon
from scipy.spatial import ConvexHull

from mjformation.geometry.sphere import Sphere
from mjformation.metrics import distance_series, energy_series, formation_error_series
from mjformation.scene.palette import agent_colors

OBSTACLE_FACE = (0.42, 0.45, 0.52)
DPI = 120
_SAMPLES_2D = 400
_SAMPLES_3D = 1500
_GRID = 160  # grid side for contouring non-convex 2-D obstacles
LENGTH = "L"  # axis unit: the scenario's length unit (its lengths have no physical unit)
UNIT_NOTE = "L = the scenario's length unit"
COMMAND_UNITS = {"acceleration": "L/s²", "velocity": "L/s"}


# The series are the metrics' own (one definition of each thesis quantity).
formation_error = formation_error_series


def cumulative_energy(traj: Any) -> np.ndarray:
    """(T+1,) E_t = sum_{s<t} || u_s ||_2 (E_0 = 0)."""
    return np.concatenate([[0.0], np.cumsum(energy_series(traj))])


def cumulative_distance(traj: Any) -> tuple[np.ndarray, np.ndarray]:
    """((T+1,) stacked D_t, (T+1,) sum over agents of each agent's path length) [L]."""
    per_agent = np.linalg.norm(np.diff(np.asarray(traj.positions), axis=0), axis=2).sum(axis=1)
    zero = [0.0]
    return (np.concatenate([zero, np.cumsum(distance_series(traj))]),
            np.concatenate([zero, np.cumsum(per_agent)]))


def _hull_xy(points: np.ndarray) -> np.ndarray:
    """(K, 2) counter-clockwise convex hull of points (M, 2)."""
    pts = np.asarray(points, float)
    if len(pts) < 3:
        return pts
    try:
        return pts[ConvexHull(pts).vertices]
    except Exception:  # noqa: BLE001  (degenerate, e.g. collinear): fall back to the points
        return pts


def obstacle_outline(obstacle: Any, inflate: float = 0.0,
                     axes: tuple[int, int] = (0, 1)) -> np.ndarray | None:
    """(K, 2) outline of a convex obstacle grown by ``inflate`` [L], or None.

    2-D: boundary samples p_k + inflate n_k ordered by angle around the centre; 3-D: the
    convex hull of the samples' projection on ``axes`` ((0, 1): the shadow from above, (0, 2):
    the silhouette from the side). None for a non-convex 2-D obstacle (use
    :func:`_contour_obstacle`).
    """
    samples = obstacle.boundary_samples(_SAMPLES_2D if obstacle.dim == 2 else _SAMPLES_3D)
    pts = np.asarray(samples.points, float) + inflate * np.asarray(samples.normals, float)
    if obstacle.dim == 2:
        if not getattr(obstacle, "convex", True):
            return None
        rel = pts - np.asarray(obstacle.center, float)[:2]
        return pts[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]))]
    return _hull_xy(pts[:, list(axes)])


def _contour_obstacle(ax: Any, obstacle: Any, level: float, **style: Any) -> None:
    """Draw {phi <= level} of a 2-D obstacle from its signed distance on a grid."""
    c = np.asarray(obstacle.center, float)
    r = float(obstacle.bounding_radius) + abs(level) + 1e-6
    xs = np.linspace(c[0] - 1.05 * r, c[0] + 1.05 * r, _GRID)
    ys = np.linspace(c[1] - 1.05 * r, c[1] + 1.05 * r, _GRID)
    gx, gy = np.meshgrid(xs, ys)
    phi = obstacle.signed_distance(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    if style.pop("filled", False):
        ax.contourf(gx, gy, phi, levels=[phi.min() - 1.0, level], **style)
    else:
        ax.contour(gx, gy, phi, levels=[level], **style)


def _draw_obstacle(ax: Any, obstacle: Any, offset: np.ndarray | None = None,
                   ghost: bool = False, axes: tuple[int, int] = (0, 1)) -> None:
    obs = obstacle if offset is None else obstacle.translated(offset)
    margin = float(getattr(obs, "margin", 0.0))
    centre = np.asarray(obs.center, float)[list(axes) if obs.dim == 3 else [0, 1]]
    face = dict(facecolor=OBSTACLE_FACE, edgecolor="0.25", lw=0.8,
                alpha=0.25 if ghost else 0.85, zorder=2)
    edge = dict(fill=False, edgecolor="0.3", lw=1.0, ls="--", zorder=2)
    if float(obs.bounding_radius) <= 1e-9:  # a point obstacle
        ax.plot(*centre, marker="x", color="0.2", ms=7, zorder=3)
        if margin > 0:
            ax.add_patch(Circle(centre, margin, **edge))
        return

    if obs.dim == 3 and isinstance(obs, Sphere):
        ax.add_patch(Circle(centre, obs.radius, **face))
        if margin > 0 and not ghost:
            ax.add_patch(Circle(centre, obs.radius + margin, **edge))
        return
    outline = obstacle_outline(obs, axes=axes)
    if outline is None:
        _contour_obstacle(ax, obs, 0.0, filled=True, colors=[OBSTACLE_FACE],
                          alpha=face["alpha"], zorder=2)
    else:
        ax.add_patch(Polygon(outline, closed=True, **face))
    if margin > 0 and not ghost:
        if obs.dim == 2:  # exact offset curve, rounded at corners
            _contour_obstacle(ax, obs, margin, colors=["0.3"], linewidths=1.0,
                              linestyles="--", zorder=2)
        else:
            ax.add_patch(Polygon(obstacle_outline(obs, margin, axes), closed=True, **edge))


def _finish(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI)
    return path


def _draw_view(ax: Any, traj: Any, obstacles: Sequence[Any], axes: tuple[int, int],
               legend: bool) -> None:
    """Paths, marks and obstacles of one projection (``axes`` (0, 1): xy, (0, 2): xz)."""
    pos = np.asarray(traj.positions, float)
    ref = np.asarray(traj.ref_positions, float)
    t = np.asarray(traj.t, float)
    n = pos.shape[1]
    a, b = axes
    colors = agent_colors(n)
    for obs in obstacles:
        _draw_obstacle(ax, obs, axes=axes)
        vel = getattr(obs, "velocity", None)
        if vel is not None and np.any(np.asarray(vel) != 0) and len(t):
            shift = (t[-1] - t[0]) * np.asarray(vel, float)
            _draw_obstacle(ax, obs, offset=shift, ghost=True, axes=axes)
            c = np.asarray(obs.center, float)
            ax.annotate("", xy=(c + shift)[[a, b]], xytext=c[[a, b]], zorder=3,
                        arrowprops=dict(arrowstyle="->", color="0.3", lw=1.0))
    for i in range(n):
        ax.plot(ref[:, i, a], ref[:, i, b], ls="--", lw=1.0, color=colors[i], alpha=0.55,
                zorder=3)
        ax.plot(pos[:, i, a], pos[:, i, b], lw=1.6, color=colors[i], zorder=4)
    ax.scatter(pos[0, :, a], pos[0, :, b], s=40, facecolors="white", edgecolors=colors,
               linewidths=1.5, zorder=5)
    ax.scatter(pos[-1, :, a], pos[-1, :, b], s=40, c=colors, edgecolors="black",
               linewidths=0.6, zorder=5)
    if getattr(traj, "centre", None) is not None and len(traj.centre):
        centre = np.asarray(traj.centre, float)
        ax.plot(centre[:, a], centre[:, b], ls=":", lw=1.0, color="0.35", zorder=3)
    if legend:
        handles = [
            Line2D([], [], color="0.2", lw=1.6, label="agent path"),
            Line2D([], [], color="0.2", lw=1.0, ls="--", alpha=0.6, label="slot reference"),
            Line2D([], [], color="0.35", lw=1.0, ls=":", label="formation centre"),
            Line2D([], [], ls="", marker="o", mfc="white", mec="0.2", label="start"),
            Line2D([], [], ls="", marker="o", mfc="0.2", mec="black", label="end"),
        ]
        if len(obstacles):
            handles.append(Patch(facecolor=OBSTACLE_FACE, edgecolor="0.25", label="obstacle"))
            if any(getattr(o, "margin", 0.0) > 0 for o in obstacles):
                handles.append(Line2D([], [], color="0.3", ls="--", lw=1.0, label="margin"))
        ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.85)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_xlabel(f"{'xyz'[a]} [{LENGTH}]")
    ax.set_ylabel(f"{'xyz'[b]} [{LENGTH}]")


def plot_top_view(traj: Any, obstacles: Sequence[Any], path: str | Path,
                  title: str = "") -> Path:
    """The xy view: agent paths, start (open) and end (filled) marks, reference slot paths
    dashed, obstacles as filled cross-sections (3-D: shadows) with dashed margin outlines;
    moving obstacles at t = 0 and, faint, at the final time. A 3-D run gets a second panel,
    the side view (xz: the obstacles' silhouettes), below the top view."""
    dim = np.asarray(traj.positions).shape[-1]
    fig = Figure(figsize=(8.0, 6.5 if dim == 2 else 10.0), layout="constrained")
    if dim == 3:
        top, side = fig.subplots(2, 1, height_ratios=(3, 2))
        _draw_view(top, traj, obstacles, (0, 1), legend=True)
        _draw_view(side, traj, obstacles, (0, 2), legend=False)
        top.set_title("top view (xy)", fontsize=10)
        side.set_title("side view (xz)", fontsize=10)
        fig.suptitle(title or "top and side view")
    else:
        ax = fig.add_subplot()
        _draw_view(ax, traj, obstacles, (0, 1), legend=True)
        ax.set_title(title or "top view")
    fig.text(0.005, 0.003, UNIT_NOTE, fontsize=7, color="0.4", ha="left", va="bottom")
    return _finish(fig, Path(path))


def mode_switches(traj: Any) -> list[tuple[float, str]]:
    """(time [s], new mode) of each change of the automaton's mode (``traj.modes``)."""
    modes = np.asarray(getattr(traj, "modes", ()))
    t = np.asarray(traj.t, float)
    if len(modes) < 2 or len(modes) != len(t):
        return []
    change = np.nonzero(modes[1:] != modes[:-1])[0] + 1
    return [(float(t[k]), str(modes[k])) for k in change]


def plot_metrics(traj: Any, path: str | Path, title: str = "") -> Path:
    """Three stacked panels over time: formation error, cumulative energy, cumulative distance;
    the automaton's mode switches as vertical lines labelled with the new mode. The legend
    numbers are the metrics.json values (mean error over k < T, 4 significant digits)."""
    t = np.asarray(traj.t, float)
    err = formation_error(traj)
    energy = cumulative_energy(traj)
    stacked, per_agent = cumulative_distance(traj)
    steps = len(err) - 1
    mean = float(err[:steps].mean()) if steps else float(err[0])  # as metrics.json
    u_unit = COMMAND_UNITS.get(str(getattr(traj, "command_kind", "acceleration")), "u")
    fig = Figure(figsize=(8.0, 7.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t, err, color="C0", lw=1.4,
                 label=f"mean {mean:.4g}, final {err[-1]:.4g} [{LENGTH}]")
    axes[0].set_ylabel(f"formation error\n‖P(x − r)‖ [{LENGTH}]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, energy, color="C3", lw=1.4, label=f"total {energy[-1]:.4g} [{u_unit}]")
    axes[1].set_ylabel(f"cumulative energy\nΣₖ ‖uₖ‖ [{u_unit}]")
    axes[1].legend(loc="upper left", fontsize=8)
    axes[2].plot(t, stacked, color="C2", lw=1.4, label=f"stacked Σ‖PΔx‖ {stacked[-1]:.4g}")
    axes[2].plot(t, per_agent, color="C2", lw=1.0, ls="--",
                 label=f"sum of agent path lengths {per_agent[-1]:.4g}")
    axes[2].set_ylabel(f"cumulative distance\n[{LENGTH}]")
    axes[2].set_xlabel(f"time [s]\n{UNIT_NOTE}; u: the controller's command [{u_unit}], "
                       "summed over the control steps k", fontsize=9)
    axes[2].legend(loc="upper left", fontsize=8)
    switches = mode_switches(traj)
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
        for ts, _ in switches:
            ax.axvline(ts, color="0.45", lw=0.9, ls=(0, (4, 3)), zorder=1)
    for ts, mode in switches:
        axes[0].annotate(mode, xy=(ts, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, -2), textcoords="offset points", rotation=90, ha="left",
                         va="top", fontsize=7, color="0.3")
    if switches:
        axes[0].plot([], [], color="0.45", lw=0.9, ls=(0, (4, 3)), label="mode switch")
        axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(title or "metrics")
    return _finish(fig, Path(path))


def plot_run(traj: Any, obstacles: Sequence[Any], out_dir: str | Path,
             title: str = "") -> list[Path]:
    """Write ``top_view.png`` and ``metrics.png`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_top_view(traj, obstacles, out / "top_view.png", title),
            plot_metrics(traj, out / "metrics.png", title)]
