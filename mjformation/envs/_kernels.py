"""The environments' per-step arithmetic in numba: one call per piece instead of a few
dozen small numpy calls (N and the obstacle count are small, so call overhead dominated).

The layouts are documented in :mod:`mjformation.envs.core`.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def geometry(p, sd, g, radius, sensing_range, n_slots):
    """(obstacle slots (N, K, d+1), contact (N,) bool, dist (N, N)) at positions p (N, d).

    sd (N, L), g (N, L, d): signed surface distances and their gradients (L <= K); a slot
    holds (q - p_i, 1), q = p_i - sd g the nearest surface point, nearest first, for
    obstacles with sd <= sensing_range. contact: the agent's ball (``radius``) overlaps an
    obstacle surface or another agent's ball. dist: centre distances between agents.
    """
    n, d = p.shape
    n_obs = sd.shape[1]
    slots = np.zeros((n, n_slots, d + 1))
    contact = np.zeros(n, np.bool_)
    for i in range(n):
        if n_obs:
            order = np.argsort(sd[i])
            if sd[i, order[0]] < radius:
                contact[i] = True
            for s in range(n_obs):
                j = order[s]
                if sd[i, j] > sensing_range:
                    break
                for c in range(d):
                    slots[i, s, c] = -sd[i, j] * g[i, j, c]
                slots[i, s, d] = 1.0
    dist = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            acc = 0.0
            for c in range(d):
                x = p[j, c] - p[i, c]
                acc += x * x
            r = np.sqrt(acc)
            dist[i, j] = r
            dist[j, i] = r
            if r < 2.0 * radius:
                contact[i] = True
                contact[j] = True
    return slots, contact, dist


@njit(cache=True)
def team(p, v, rp, rv, cdot, slots):
    """The team's flat observation (float32)."""
    n, d = p.shape
    size = 2 * n * d + d + slots.size
    out = np.empty(size, np.float32)
    m = 0
    for i in range(n):
        for c in range(d):
            out[m] = p[i, c] - rp[i, c]
            m += 1
    for i in range(n):
        for c in range(d):
            out[m] = v[i, c] - rv[i, c]
            m += 1
    for c in range(d):
        out[m] = cdot[c]
        m += 1
    flat = slots.ravel()
    for s in range(flat.size):
        out[m + s] = flat[s]
    return out


@njit(cache=True)
def local(p, v, rp, rv, cdot, dist, slots, n_neighbours, sensing_range):
    """(N, local size) float32: own slot error, cdot, neighbour slots, obstacle slots."""
    n, d = p.shape
    width = 3 * d + 1
    obs_size = slots.shape[1] * (d + 1)
    out = np.zeros((n, 3 * d + n_neighbours * width + obs_size), np.float32)
    for i in range(n):
        for c in range(d):
            out[i, c] = p[i, c] - rp[i, c]
            out[i, d + c] = v[i, c] - rv[i, c]
            out[i, 2 * d + c] = cdot[c]
        if n_neighbours and n > 1:
            key = dist[i].copy()
            key[i] = np.inf
            order = np.argsort(key)
            for s in range(min(n_neighbours, n - 1)):
                j = order[s]
                if key[j] > sensing_range:
                    break
                base = 3 * d + s * width
                for c in range(d):
                    dp = p[j, c] - p[i, c]
                    out[i, base + c] = dp
                    out[i, base + d + c] = v[j, c] - v[i, c]
                    out[i, base + 2 * d + c] = dp - (rp[j, c] - rp[i, c])
                out[i, base + 3 * d] = 1.0
        base = 3 * d + n_neighbours * width
        flat = slots[i].ravel()
        for s in range(obs_size):
            out[i, base + s] = flat[s]
    return out


@njit(cache=True)
def squared_norms(a, b, scale):
    """(N,) |a_i - b_i|^2 * scale (b None-free: pass zeros for |a_i|^2)."""
    n, d = a.shape
    out = np.empty(n)
    for i in range(n):
        acc = 0.0
        for c in range(d):
            x = a[i, c] - b[i, c]
            acc += x * x
        out[i] = acc * scale
    return out
