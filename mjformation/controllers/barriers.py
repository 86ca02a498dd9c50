"""Geometry for the QP controllers' safety rows: half-spaces, slots, pair planes.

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

Batched path (the controllers'): :meth:`ObstacleTable.halfspaces` and
:meth:`ObstacleTable.segment_halfspaces` query every obstacle of a kind at once (the table's
:class:`~mjformation.geometry.queries.ObstacleSet`), :func:`select_slots` / :func:`gather_slots`
keep each point's K nearest by barrier value; :func:`nearest_slots` (broad phase by bounding
radius, one ``halfspace`` call per obstacle) is the simple reference the batched path is tested
against. :func:`segment_closest`
gives the closest points of two segments (the MPC's terminal pair planes); the braking law
and the MPC's braking terminal set are in :mod:`mjformation.qp.braking`.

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

from mjformation.core.numeric import einsum
from mjformation.geometry.base import Obstacle
from mjformation.geometry.queries import ObstacleSet

DEFAULT_BACKOFF = 1e-3  # [units] safety-row back-off, above the QP residual (1e-5 relative)



@dataclass
class ObstacleTable:
    """Static per-obstacle arrays: centers (n_o, d), bounding radii (n_o,), inflation
    rho_o = margin + agent radius + backoff (n_o,), velocities (n_o, d) [units/s]; ``batch``:
    the same obstacles as per-kind arrays (:class:`ObstacleSet`) for the batched queries
    :meth:`halfspaces` and :meth:`segment_halfspaces`."""

    obstacles: Sequence[Obstacle]
    centers: np.ndarray
    bounding: np.ndarray
    inflate: np.ndarray
    velocities: np.ndarray
    batch: ObstacleSet | None = None

    def __post_init__(self) -> None:
        if self.batch is None:
            self.batch = ObstacleSet(self.obstacles, self.centers.shape[1])
        self.moving = bool(np.any(self.velocities))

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
        assert self.batch is not None
        self.batch.refresh(self.obstacles)

    @property
    def count(self) -> int:
        return len(self.obstacles)

    def halfspaces(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tangent half-spaces of every obstacle at every point, batched by kind.

        points (M, d), or (M, L, d) paired (point [m, l] for obstacle l). Returns
        (h (M, L), n (M, L, d)): h = sd - rho_o (the barrier value, exact) and the unit normal;
        the half-space is n . x >= b with b = n . p - h, i.e. ``halfspace(p, rho_o)``.
        """
        assert self.batch is not None
        sd, n = self.batch.distance_gradient(points)
        return sd - self.inflate, n

    def barrier_values(self, points: np.ndarray) -> np.ndarray:
        """h (M, L) = sd - rho_o of every obstacle at points (M, d): the first output of
        :meth:`halfspaces` (the same bits) without the normals."""
        assert self.batch is not None
        return self.batch.signed_distance(points) - self.inflate

    def segment_halfspaces(self, p0: np.ndarray, p1: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Separating half-spaces of the segments [p0_m, p1_m] (M, d) from every inflated
        obstacle: (h (M, L), n (M, L, d), s (M, L, d)) with s the segment point nearest to the
        obstacle, h = sd(s) - rho_o and n the normal there; the half-space n . x >= n . s - h
        contains the whole segment when h >= 0 (see ObstacleSet.segment_distance_gradient)."""
        assert self.batch is not None
        sd, n, s = self.batch.segment_distance_gradient(p0, p1)
        return sd - self.inflate, n, s


def select_slots(h: np.ndarray, k_slots: int) -> np.ndarray | None:
    """(M, K) column indices of the K smallest barrier values h (M, L) per row, nearest first
    (None when L <= K: slot k is obstacle k, no gathering needed)."""
    m, n_l = h.shape
    if n_l <= k_slots:
        return None
    if n_l <= 32:
        return np.argsort(h, axis=1)[:, :k_slots]
    idx = np.argpartition(h, k_slots - 1, axis=1)[:, :k_slots]
    order = np.argsort(np.take_along_axis(h, idx, axis=1), axis=1)
    return np.take_along_axis(idx, order, axis=1)


def gather_slots(slots: np.ndarray, *arrays: np.ndarray) -> list[np.ndarray]:
    """The entries of arrays (M, L, ...) at the slots (M, K): (M, K, ...) each, by one flat
    index (``take_along_axis`` costs several microseconds of Python per call)."""
    m, k = slots.shape
    n_l = arrays[0].shape[1]
    flat = (slots + n_l * np.arange(m)[:, None]).ravel()
    return [a.reshape((m * n_l,) + a.shape[2:])[flat].reshape((m, k) + a.shape[2:])
            for a in arrays]


def segment_closest(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(s, t) (M,) in [0, 1]: the closest points a0 + s (a1 - a0), b0 + t (b1 - b0) of two
    segments (rows of (M, d) arrays), the classical clamped solution (Ericson, Real-Time
    Collision Detection, 5.1.9), vectorised; degenerate segments (points) are handled."""
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = einsum("md,md->m", d1, d1)
    e = einsum("md,md->m", d2, d2)
    b = einsum("md,md->m", d1, d2)
    c = einsum("md,md->m", d1, r)
    f = einsum("md,md->m", d2, r)
    eps = 1e-14
    pa, pe = a > eps, e > eps
    a_s, e_s = np.where(pa, a, 1.0), np.where(pe, e, 1.0)
    denom = a * e - b * b
    s = np.where(denom > eps * np.maximum(a * e, eps), (b * f - c * e) / np.where(
        denom > 0.0, denom, 1.0), 0.0)
    s = np.minimum(np.maximum(s, 0.0), 1.0)
    t = (b * s + f) / e_s
    s = np.where(t < 0.0, -c / a_s, np.where(t > 1.0, (b - c) / a_s, s))
    s = np.where(pe, s, -c / a_s)  # b is a point: nearest point of a to it
    s = np.where(pa, np.minimum(np.maximum(s, 0.0), 1.0), 0.0)
    t = np.where(pa, t, f / e_s)  # a is a point: nearest point of b to it
    t = np.where(pe, np.minimum(np.maximum(t, 0.0), 1.0), 0.0)
    return s, t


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
    lb = np.sqrt(einsum("mod,mod->mo", diff, diff)) - table.bounding - table.inflate
    if table.count <= k_slots:
        out = np.full((m, k_slots), -1, np.int64)
        out[:, : table.count] = np.where(lb <= range_, np.arange(table.count), -1)
        return out
    idx = np.argsort(lb, axis=1)[:, :k_slots]
    return np.where(np.take_along_axis(lb, idx, axis=1) <= range_, idx, -1)


def unit_pairs(diff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit rows (M, d), norms (M,)) of diff (M, d); a zero row gets the first axis."""
    dist = np.sqrt(einsum("md,md->m", diff, diff))
    n = diff / np.maximum(dist, 1e-12)[:, None]
    if dist.size and np.minimum.reduce(dist) <= 1e-12:  # (no ndarray.min wrapper)
        bad = dist <= 1e-12
        n[bad] = 0.0
        n[bad, 0] = 1.0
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
            dist = np.sqrt(einsum("md,md->m", diff, diff)) - extent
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
        near = np.sqrt(einsum("md,md->m", diff, diff)) - extent <= range_
        return bool(np.all(self._held[iu[near], ju[near]]))


def pair_normals(rd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dist (M,), n (M, d)) of pair differences rd = p_i - p_j (M, d): |rd| and rd / |rd|,
    the unit separating direction (e_x for coincident agents, where it is undefined)."""
    dist = np.sqrt(einsum("md,md->m", rd, rd))
    n = rd / np.maximum(dist, 1e-12)[:, None]
    if dist.min() <= 1e-12:
        n[dist <= 1e-12] = np.eye(rd.shape[1])[0]
    return dist, n
