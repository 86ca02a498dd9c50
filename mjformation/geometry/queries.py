"""Queries over a whole scene's obstacles."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjformation.geometry.base import Obstacle


def signed_distances(obstacles: Sequence[Obstacle], p: np.ndarray) -> np.ndarray:
    """(M, L) signed distance of each point of p (M, d) to each of the L obstacles' surface.

    Margins are not included. With no obstacles the result has shape (M, 0).
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    if not obstacles:
        return np.zeros((len(p), 0))
    return np.stack([o.signed_distance(p) for o in obstacles], axis=1)


def min_clearance(obstacles: Sequence[Obstacle], p: np.ndarray, radius: float) -> np.ndarray:
    """(M,) clearance min_l phi_l(p) - radius of agents of ``radius`` [units] at p (M, d).

    Negative means the agent's ball overlaps an obstacle; +inf when there are no obstacles.
    """
    p = np.atleast_2d(np.asarray(p, dtype=float))
    if not obstacles:
        return np.full(len(p), np.inf)
    return signed_distances(obstacles, p).min(axis=1) - float(radius)
