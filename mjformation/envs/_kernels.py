"""The environments' per-step arithmetic in numba: one call per piece instead of a few
dozen small numpy calls (N and the obstacle count are small, so call overhead dominated).

The layouts are documented in :mod:`mjformation.envs.core`.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _order(key, out):
    """Indices of ``key`` ascending into ``out`` (insertion sort: a handful of entries)."""
    n = key.size
    for a in range(n):
        out[a] = a
    for a in range(1, n):
        j = out[a]
        b = a - 1
        while b >= 0 and key[out[b]] > key[j]:
            out[b + 1] = out[b]
            b -= 1
        out[b + 1] = j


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
    order = np.empty(n_obs, np.int64)
    for i in range(n):
        if n_obs:
            _order(sd[i], order)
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
    order = np.empty(n, np.int64)
    key = np.empty(n)
    for i in range(n):
        for c in range(d):
            out[i, c] = p[i, c] - rp[i, c]
            out[i, d + c] = v[i, c] - rv[i, c]
            out[i, 2 * d + c] = cdot[c]
        if n_neighbours and n > 1:
            key[:] = dist[i]
            key[i] = np.inf
            _order(key, order)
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
def command(action, bound, scale):
    """The command of an action (N, d): clipped to [-bound, bound], times ``scale``; NaN
    stays NaN (the Simulation brakes for it and records a fallback)."""
    n, d = action.shape
    u = np.empty((n, d))
    for i in range(n):
        for c in range(d):
            x = action[i, c]
            if x > bound:
                x = bound
            elif x < -bound:
                x = -bound
            u[i, c] = x * scale
    return u


@njit(cache=True)
def rewards(p, rp, u, contact, w_f, w_u, w_c):
    """(per-agent rewards (N,), sum of |p_i - r_i|^2, of |u_i|^2, of contact_i): the reward
    -(w_f |p_i - r_i|^2 + w_u |u_i|^2 + w_c contact_i) per agent (w_u already over u_max^2)."""
    n, d = p.shape
    out = np.empty(n)
    f_sum = u_sum = c_sum = 0.0
    for i in range(n):
        f = 0.0
        e = 0.0
        for c in range(d):
            x = p[i, c] - rp[i, c]
            f += x * x
            e += u[i, c] * u[i, c]
        k = 1.0 if contact[i] else 0.0
        out[i] = -(w_f * f + w_u * e + w_c * k)
        f_sum += f
        u_sum += e
        c_sum += k
    return out, f_sum, u_sum, c_sum
