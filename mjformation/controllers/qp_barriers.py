"""Geometry for the QP controllers' safety rows: broad phase, tangent half-spaces, pair planes.

Obstacles are used only through the :class:`~mjformation.geometry.base.Obstacle` interface,
so every shape works. For an agent of radius r at p and an obstacle with margin m_o, the
inflation is ``rho_o = m_o + r + backoff`` and the tangent half-space at the surface point q
nearest to a linearisation point p_bar is

    n' x >= b,   (n, b) = obstacle.halfspace(p_bar, inflate=rho_o),   b = n' q + rho_o,

so ``h(p_bar) = n' p_bar - b`` is the signed distance minus the inflation (exact for a convex
obstacle, inside or outside) and, for a convex obstacle, n' x >= b excludes the whole inflated
obstacle (the signed distance of a convex set is convex, so the tangent plane under-estimates
it: h(x) >= n' x - b for every x).

Broad phase: ``lower_bound = |p - center| - bounding_radius - rho_o`` never exceeds the true
h(p); an obstacle is a candidate for a point when lower_bound <= range, and each point keeps
its K nearest candidates (by lower bound; slot k = obstacle k when there are at most K) in
fixed *slots*, so rows have a fixed pattern
(slot k of agent i always acts on agent i's variables) whichever obstacle fills the slot.

Agent pairs: the separating plane between p_i and p_j at linearisation points (p_bar_i,
p_bar_j) has the unit normal n_ij = (p_bar_i - p_bar_j) / |p_bar_i - p_bar_j|; since
|x_i - x_j| >= n_ij' (x_i - x_j) (Cauchy-Schwarz), n_ij' (x_i - x_j) >= 2 r + m_a is a
conservative linear separation row. Pairs live in a :class:`PairPattern`: all pairs for small
teams (the pattern never changes), or pairs within a pattern range for large teams (rebuilt,
with the QP, only when a pair comes within sensing range that the pattern does not hold).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mjformation.geometry.base import Obstacle

DEFAULT_BACKOFF = 1e-3  # [units] safety-row back-off, above the QP residual (1e-5 relative)


@dataclass
class ObstacleTable:
    """Static per-obstacle arrays: centers (n_o, d), bounding radii (n_o,), inflation
    rho_o = margin + agent radius + backoff (n_o,), velocities (n_o, d) [units/s]."""

    obstacles: Sequence[Obstacle]
    centers: np.ndarray
    bounding: np.ndarray
    inflate: np.ndarray
    velocities: np.ndarray

    @classmethod
    def build(cls, obstacles: Sequence[Obstacle], dim: int, agent_radius: float,
              backoff: float = DEFAULT_BACKOFF, extra_margin: float = 0.0) -> ObstacleTable:
        obstacles = tuple(obstacles)
        n = len(obstacles)
        centers = np.zeros((n, dim))
        bounding = np.zeros(n)
        inflate = np.zeros(n)
        vel = np.zeros((n, dim))
        for k, ob in enumerate(obstacles):
            centers[k] = np.asarray(ob.center, float)[:dim]
            bounding[k] = float(ob.bounding_radius)
            inflate[k] = float(ob.margin) + agent_radius + backoff + extra_margin
            v = getattr(ob, "velocity", None)
            if v is not None:
                vel[k] = np.asarray(v, float)[:dim]
        return cls(obstacles, centers, bounding, inflate, vel)

    def refresh(self, obstacles: Sequence[Obstacle]) -> None:
        """Adopt the obstacles of this step (moved copies): new objects and centers."""
        self.obstacles = tuple(obstacles)
        for k, ob in enumerate(self.obstacles):
            self.centers[k] = np.asarray(ob.center, float)[: self.centers.shape[1]]

    @property
    def count(self) -> int:
        return len(self.obstacles)


def nearest_slots(points: np.ndarray, table: ObstacleTable, k_slots: int, range_: float
                  ) -> np.ndarray:
    """(M, K) obstacle index per slot for points (M, d), -1 for an empty slot.

    Candidates have lower bound |p - c| - bounding - rho <= range_. With at most K obstacles
    slot k holds obstacle k (no sorting needed); otherwise the slots hold the K candidates
    with the smallest lower bounds, nearest first.
    """
    m = points.shape[0]
    if table.count == 0 or k_slots == 0 or m == 0:
        return np.full((m, k_slots), -1, np.int64)
    diff = points[:, None, :] - table.centers[None, :, :]
    lb = np.sqrt(np.einsum("mod,mod->mo", diff, diff)) - table.bounding - table.inflate
    if table.count <= k_slots:
        out = np.full((m, k_slots), -1, np.int64)
        out[:, : table.count] = np.where(lb <= range_, np.arange(table.count), -1)
        return out
    idx = np.argsort(lb, axis=1)[:, :k_slots]
    return np.where(np.take_along_axis(lb, idx, axis=1) <= range_, idx, -1)


def slot_halfspaces(points: np.ndarray, slots: np.ndarray, table: ObstacleTable,
                    shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tangent half-spaces (n (M, K, d), b (M, K)) at points (M, d) for the filled slots.

    shift: optional (M, K, d) displacement of each slot's obstacle (moving obstacles at a
    later time): the half-space of the moved obstacle is (n, b + n' shift), computed at
    p - shift. Empty slots get n = 0, b = 0 (their rows are switched off by the caller).
    One ``halfspace`` call per obstacle in use, over all the points it serves.
    """
    m, k = slots.shape
    d = points.shape[1]
    n = np.zeros((m, k, d))
    b = np.zeros((m, k))
    used = np.zeros(table.count + 1, bool)
    used[slots.ravel()] = True  # index -1 marks the extra last entry
    for o in np.flatnonzero(used[:-1]):
        rows, cols = np.nonzero(slots == o)
        p = points[rows]
        if shift is not None:
            s = shift[rows, cols]
            nn, bb = table.obstacles[o].halfspace(p - s, inflate=table.inflate[o])
            bb = bb + np.einsum("md,md->m", nn, s)
        else:
            nn, bb = table.obstacles[o].halfspace(p, inflate=table.inflate[o])
        n[rows, cols] = nn
        b[rows, cols] = bb
    return n, b


def unit_pairs(diff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit rows (M, d), norms (M,)) of diff (M, d); a zero row gets the first axis."""
    dist = np.sqrt(np.einsum("md,md->m", diff, diff))
    n = np.zeros_like(diff)
    ok = dist > 1e-12
    n[ok] = diff[ok] / dist[ok, None]
    if not np.all(ok):
        n[~ok, 0] = 1.0
    return n, dist


class PairPattern:
    """The agent pairs (I[k], J[k]), I < J, that own rows in a QP.

    ``all`` holds every pair (never changes); otherwise the pairs within ``pattern_range``
    of the positions it was built from. ``covers(p, range)`` says whether every pair within
    ``range`` at p is held (else the caller rebuilds the pattern and its QP).
    """

    def __init__(self, n_agents: int, positions: np.ndarray | None = None,
                 pattern_range: float | None = None, extent: float = 0.0):
        self.n_agents = n_agents
        self.full = positions is None
        iu, ju = np.triu_indices(n_agents, 1)
        if not self.full:
            assert positions is not None and pattern_range is not None
            diff = positions[iu] - positions[ju]
            dist = np.sqrt(np.einsum("md,md->m", diff, diff)) - extent
            keep = dist <= pattern_range
            iu, ju = iu[keep], ju[keep]
        self.I = iu.astype(np.int64)
        self.J = ju.astype(np.int64)
        self._held = np.zeros((n_agents, n_agents), bool)
        self._held[self.I, self.J] = True

    @property
    def count(self) -> int:
        return len(self.I)

    def covers(self, positions: np.ndarray, range_: float, extent: float = 0.0) -> bool:
        if self.full:
            return True
        iu, ju = np.triu_indices(self.n_agents, 1)
        diff = positions[iu] - positions[ju]
        near = np.sqrt(np.einsum("md,md->m", diff, diff)) - extent <= range_
        return bool(np.all(self._held[iu[near], ju[near]]))
