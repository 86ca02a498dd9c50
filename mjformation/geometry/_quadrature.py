"""Boundary quadrature rules: pieces that the shapes glue into a :class:`BoundarySamples`.

Every rule returns (points (K, d), unit outward normals (K, d), weights (K,)) whose weights sum
to the *exact* measure of its piece (area in 3-D, arc length in 2-D), so
sum_k w_k f(beta_k) -> integral over B of f dS as the spacing h -> 0:

- flat pieces (rectangles, triangles, segments): midpoint rule on congruent cells
  (error O(h^2) for smooth f);
- arcs and discs: midpoint rule in the angle (spectral on a full circle) and in the radius;
- spheres: a Fibonacci lattice, equal weights 4 pi r^2 / K.

A shape with area A (perimeter P) asked for about n points uses the spacing
h = sqrt(A / n) (h = P / n) on every piece, so points are spread in proportion to measure.
"""

from __future__ import annotations

import numpy as np

from mjformation.geometry.base import BoundarySamples

Rule = tuple[np.ndarray, np.ndarray, np.ndarray]

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def cells(length: float, h: float, minimum: int = 1) -> int:
    """Number of cells of about size h on a piece of the given length."""
    return max(minimum, int(round(length / h))) if length > 0 else 0


def fibonacci_sphere(n: int) -> np.ndarray:
    """n near-uniform unit directions (n, 3): z_k = 1 - (2k + 1)/n, phi_k = k * golden angle.

    Each point owns an equal-area band of height 2/n, hence equal weights.
    """
    k = np.arange(n)
    z = 1.0 - (2.0 * k + 1.0) / n
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = k * GOLDEN_ANGLE
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def sphere_rule(center: np.ndarray, radius: float, n: int) -> Rule:
    """Fibonacci lattice on a sphere (3-D): equal weights 4 pi r^2 / n."""
    u = fibonacci_sphere(max(n, 1))
    w = np.full(len(u), 4.0 * np.pi * radius**2 / len(u))
    return center + radius * u, u, w


def rectangle_rule(origin: np.ndarray, edge_u: np.ndarray, edge_v: np.ndarray,
                   normal: np.ndarray, h: float) -> Rule:
    """Midpoint grid on the parallelogram origin + s edge_u + t edge_v, s, t in [0, 1]."""
    nu = cells(float(np.linalg.norm(edge_u)), h)
    nv = cells(float(np.linalg.norm(edge_v)), h)
    s = (np.arange(nu) + 0.5) / nu
    t = (np.arange(nv) + 0.5) / nv
    ss, tt = np.meshgrid(s, t, indexing="ij")
    pts = origin + ss.reshape(-1, 1) * edge_u + tt.reshape(-1, 1) * edge_v
    area = float(np.linalg.norm(np.cross(edge_u, edge_v)))
    w = np.full(len(pts), area / (nu * nv))
    return pts, np.tile(normal, (len(pts), 1)), w


def triangle_rule(tri: np.ndarray, normals: np.ndarray, h: float) -> Rule:
    """Centroids of the k^2 congruent sub-triangles of each triangle, weight area / k^2.

    tri: (F, 3, 3) triangle corners; normals: (F, 3) unit outward normals; each triangle of
    area A is split into k^2 cells, k = max(1, round(sqrt(A) / h)) (the uniform barycentric
    subdivision: k parts per edge), so the count is about A / h^2 per triangle.
    """
    pts, nrm, wts = [], [], []
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    ks = np.maximum(1, np.round(np.sqrt(area) / h)).astype(int)
    for k in np.unique(ks):
        sel = ks == k
        # barycentric (s, t) of the sub-triangle centroids: "up" cells i + j <= k - 1,
        # "down" cells i + j <= k - 2; all k^2 cells have area A / k^2.
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up = (i + j) <= k - 1
        down = (i + j) <= k - 2
        s = np.concatenate([(3 * i[up] + 1), (3 * i[down] + 2)]) / (3.0 * k)
        t = np.concatenate([(3 * j[up] + 1), (3 * j[down] + 2)]) / (3.0 * k)
        p = (tri[sel, 0][:, None, :] + s[None, :, None] * e1[sel][:, None, :]
             + t[None, :, None] * e2[sel][:, None, :])
        pts.append(p.reshape(-1, 3))
        nrm.append(np.repeat(normals[sel], len(s), axis=0))
        wts.append(np.repeat(area[sel] / k**2, len(s)))
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(wts)


def disc_rule(center: np.ndarray, normal: np.ndarray, e1: np.ndarray, e2: np.ndarray,
              radius: float, h: float) -> Rule:
    """Flat disc (3-D) of the given radius in the plane spanned by unit e1, e2.

    Rings of width r / n_r; ring i gets round(2 pi r_mid / h) points at its mid radius, each
    weighted by the exact ring area over the count (the innermost ring may be one centre point).
    """
    n_r = cells(radius, h)
    edges = np.linspace(0.0, radius, n_r + 1)
    pts, wts = [], []
    for r0, r1 in zip(edges[:-1], edges[1:], strict=True):
        ring_area = np.pi * (r1**2 - r0**2)
        r_mid = 0.5 * (r0 + r1)
        n_t = cells(2.0 * np.pi * r_mid, h)
        if n_t == 1 and r0 == 0.0:
            pts.append(center[None, :])
        else:
            n_t = max(n_t, 3)
            th = 2.0 * np.pi * (np.arange(n_t) + 0.5) / n_t
            pts.append(center + r_mid * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2))
        wts.append(np.full(len(pts[-1]), ring_area / len(pts[-1])))
    p = np.concatenate(pts)
    return p, np.tile(normal, (len(p), 1)), np.concatenate(wts)


def cylinder_side_rule(center: np.ndarray, axis: np.ndarray, e1: np.ndarray, e2: np.ndarray,
                       radius: float, half_height: float, h: float) -> Rule:
    """Lateral surface of a finite cylinder (3-D): midpoint grid in (angle, height)."""
    n_t = cells(2.0 * np.pi * radius, h, minimum=3)
    n_z = cells(2.0 * half_height, h)
    if n_z == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    th = 2.0 * np.pi * (np.arange(n_t) + 0.5) / n_t
    z = -half_height + 2.0 * half_height * (np.arange(n_z) + 0.5) / n_z
    tt, zz = np.meshgrid(th, z, indexing="ij")
    tt, zz = tt.reshape(-1), zz.reshape(-1)
    radial = np.cos(tt)[:, None] * e1 + np.sin(tt)[:, None] * e2
    pts = center + radius * radial + zz[:, None] * axis
    w = np.full(len(pts), 2.0 * np.pi * radius * 2.0 * half_height / len(pts))
    return pts, radial, w


def segment_rule(a: np.ndarray, b: np.ndarray, normal: np.ndarray, h: float) -> Rule:
    """Midpoint rule on the 2-D segment a -> b with constant outward normal."""
    length = float(np.linalg.norm(b - a))
    n = cells(length, h)
    if n == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    s = (np.arange(n) + 0.5) / n
    pts = a + s[:, None] * (b - a)
    return pts, np.tile(normal, (n, 1)), np.full(n, length / n)


def arc_rule(center: np.ndarray, radius: float, theta0: float, theta1: float,
             h: float, minimum: int = 1) -> Rule:
    """Midpoint rule in the angle on the 2-D arc theta0 -> theta1 [rad] (outward = radial)."""
    length = radius * abs(theta1 - theta0)
    n = cells(length, h, minimum=minimum)
    th = theta0 + (theta1 - theta0) * (np.arange(n) + 0.5) / n
    u = np.stack([np.cos(th), np.sin(th)], axis=1)
    return center + radius * u, u, np.full(n, length / n)


def polygon_rule(vertices: np.ndarray, h: float) -> Rule:
    """Per-edge midpoint rule on a counter-clockwise convex polygon (V, 2)."""
    nxt = np.roll(vertices, -1, axis=0)
    parts = []
    for a, b in zip(vertices, nxt, strict=True):
        e = b - a
        normal = np.array([e[1], -e[0]]) / np.linalg.norm(e)  # CCW: outward is edge turned -90
        parts.append(segment_rule(a, b, normal, h))
    return combine(parts)


def combine(parts: list[Rule]) -> Rule:
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]))


def samples(rule: Rule) -> BoundarySamples:
    """Freeze a rule into read-only BoundarySamples."""
    pts, nrm, w = (np.ascontiguousarray(a, dtype=float) for a in rule)
    for a in (pts, nrm, w):
        a.flags.writeable = False
    return BoundarySamples(points=pts, normals=nrm, weights=w)
