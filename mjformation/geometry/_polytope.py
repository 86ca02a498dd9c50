"""Exact distance queries for convex polytopes given by their boundary facets.

A convex polytope P = {x : n_f . x <= b_f for all facets f}. For a point p:

- inside (every n_f . p - b_f <= 0): phi = max_f (n_f . p - b_f) <= 0. The ball of radius
  |phi| around p lies in every half-space, so it is in P and touches the nearest facet plane at
  q = p - phi n_f, which is therefore the nearest boundary point; grad phi = n_f.
- outside: phi = min_f |p - closest point of facet f| (the facets are segments in 2-D and
  triangles in 3-D), grad phi = (p - q) / phi.

Queries are vectorised over the M points and the F facets, in chunks of points so the (M, F)
work arrays stay small.
"""

from __future__ import annotations

import numpy as np

_CHUNK_ELEMENTS = 1 << 20  # (points x facets) per chunk


def _segment_closest(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest points (M, F, d) on the F segments a -> b (F, d) to the points p (M, d)."""
    e = b - a
    t = np.einsum("mfd,fd->mf", p[:, None, :] - a[None], e) / np.einsum("fd,fd->f", e, e)
    t = np.clip(t, 0.0, 1.0)
    return a[None] + t[..., None] * e[None]


def _triangle_closest(p: np.ndarray, tri: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Closest points (M, F, 3) on the F triangles tri (F, 3, 3) to the points p (M, 3).

    Candidates: the projection on the plane when its barycentric coordinates are in the
    triangle, else the nearest of the three edges (the closest point of a triangle is either
    interior or on its boundary).
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    d00 = np.einsum("fd,fd->f", e1, e1)
    d01 = np.einsum("fd,fd->f", e1, e2)
    d11 = np.einsum("fd,fd->f", e2, e2)
    denom = d00 * d11 - d01 * d01
    ap = p[:, None, :] - a[None]  # (M, F, 3)
    d20 = np.einsum("mfd,fd->mf", ap, e1)
    d21 = np.einsum("mfd,fd->mf", ap, e2)
    v = (d11 * d20 - d01 * d21) / denom
    w = (d00 * d21 - d01 * d20) / denom
    interior = (v >= 0.0) & (w >= 0.0) & (v + w <= 1.0)
    height = np.einsum("mfd,fd->mf", ap, normals)
    best = p[:, None, :] - height[..., None] * normals[None]
    best_d2 = np.where(interior, height**2, np.inf)
    for s, t in ((a, b), (b, c), (c, a)):
        q = _segment_closest(p, s, t)
        d2 = np.sum((p[:, None, :] - q) ** 2, axis=2)
        better = d2 < best_d2
        best = np.where(better[..., None], q, best)
        best_d2 = np.where(better, d2, best_d2)
    return best


def polytope_query(p: np.ndarray, facets: np.ndarray, normals: np.ndarray,
                   offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phi (M,), nearest point (M, d), gradient (M, d)) for points p (M, d).

    facets: (F, d, d) the corners of each boundary facet (segments in 2-D, triangles in 3-D);
    normals: (F, d) unit outward normals; offsets: (F,) b_f = n_f . (a corner of f).
    """
    m, d = p.shape
    phi = np.empty(m)
    near = np.empty((m, d))
    grad = np.empty((m, d))
    step = max(1, _CHUNK_ELEMENTS // max(1, len(facets)))
    for lo in range(0, m, step):
        pc = p[lo:lo + step]
        plane = pc @ normals.T - offsets  # (m, F)
        k = np.argmax(plane, axis=1)
        depth = plane[np.arange(len(pc)), k]
        inside = depth <= 0.0
        sl = slice(lo, lo + len(pc))
        phi_c = depth.copy()
        near_c = pc - depth[:, None] * normals[k]
        grad_c = normals[k].copy()
        out = ~inside
        if np.any(out):
            po = pc[out]
            if d == 2:
                cand = _segment_closest(po, facets[:, 0], facets[:, 1])
            else:
                cand = _triangle_closest(po, facets, normals)
            d2 = np.sum((po[:, None, :] - cand) ** 2, axis=2)
            j = np.argmin(d2, axis=1)
            q = cand[np.arange(len(po)), j]
            dist = np.sqrt(d2[np.arange(len(po)), j])
            phi_c[out] = dist
            near_c[out] = q
            # a point on the surface up to rounding keeps its facet normal (no 0 / 0)
            ok = dist > 1e-12
            g = grad_c[out]
            g[ok] = (po[ok] - q[ok]) / dist[ok, None]
            grad_c[out] = g
        phi[sl], near[sl], grad[sl] = phi_c, near_c, grad_c
    return phi, near, grad
