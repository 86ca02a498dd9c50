"""Oriented box (3-D) / rotated rectangle (2-D) obstacle.

In the box frame q = R^T (p - c) with half sizes h (d,), let e = |q| - h (componentwise):

    phi(p) = | max(e, 0) | + min(max_k e_k, 0)

Outside, the nearest point is the clamp clip(q, -h, h) and grad phi = (q - clip(q)) / phi
(rotated back by R); inside, it is the projection onto the face k = argmax_k e_k, whose
normal sign(q_k) e_k is the gradient. 3-D rotation: MuJoCo's intrinsic xyz ``euler`` [deg];
2-D: the z angle only (the xy cross-section of a box that is not tilted).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjformation.core.numeric import einsum
from mjformation.geometry import _quadrature as quad
from mjformation.geometry._frames import (
    as_points,
    as_vector,
    euler3,
    euler_to_matrix,
    planar_matrix,
    planar_yaw,
    positive,
)
from mjformation.geometry._shape import DEFAULT_HEIGHT, Shape
from mjformation.geometry.base import BoundarySamples


def boxes_distance_gradient(centers: np.ndarray, rotations: np.ndarray, half_sizes: np.ndarray,
                            p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched box queries: sd (..., L) and gradient g (..., L, d), the same formulas as
    :class:`Box` (local q = R_l^T (p - c_l), e = |q| - h_l, phi = |max(e, 0)| + min(max e, 0)).

    p: (..., L, d) (point p[..., l] against box l) or broadcastable, e.g. (M, 1, d);
    centers (L, d), rotations (L, d, d) (columns = box axes), half_sizes (L, d).
    Outside the gradient is sign(q) max(e, 0) / |max(e, 0)| rotated back; on or inside the
    surface (|max(e, 0)| <= 1e-12) it is the normal of the face k = argmax e.
    """
    q = einsum("...lk,lkj->...lj", p - centers, rotations)
    e = np.abs(q) - half_sizes
    out = np.maximum(e, 0.0)
    dout = np.sqrt(einsum("...k,...k->...", out, out))
    sd = dout + np.minimum(e.max(axis=-1), 0.0)
    sgn = np.where(q >= 0.0, 1.0, -1.0)
    g = sgn * out / np.maximum(dout, 1e-12)[..., None]
    on = dout <= 1e-12
    if on.any():
        face = np.zeros_like(g)
        np.put_along_axis(face, e.argmax(axis=-1)[..., None], 1.0, axis=-1)
        g = np.where(on[..., None], face * sgn, g)
    return sd, einsum("...lj,lkj->...lk", g, rotations)


def boxes_segment_parameter(centers: np.ndarray, rotations: np.ndarray, half_sizes: np.ndarray,
                            p0: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """lam (M, L) in [0, 1] minimising the distance from p0 + lam delta (segments (M, d)) to
    each box l outside it, exactly.

    In the box frame q(lam) = q0 + lam dq and F(lam) = sum_k max(|q_k| - h_k, 0)^2 (the squared
    outside distance) is convex and C^1 with a piecewise linear derivative
    F'(lam) = 2 sum_k max(|q_k| - h_k, 0) sign(q_k) dq_k, whose breakpoints are the lam where
    q_k = +-h_k. F' is evaluated at 0, 1 and every breakpoint in between (sorted); the root
    lies between the first two consecutive candidates where F' changes sign and, F' being
    linear there, is found by one interpolation. (A segment that enters the box gets its
    entry point: any point of zero outside distance.)
    """
    q0 = einsum("mlk,lkj->mlj", p0[:, None, :] - centers, rotations)  # (M, L, d)
    dq = einsum("mk,lkj->mlj", delta, rotations)
    safe = np.where(np.abs(dq) > 1e-15, dq, np.inf)  # no motion along k: no breakpoint
    brk = np.concatenate([(half_sizes - q0) / safe, (-half_sizes - q0) / safe], axis=-1)
    m, n_l = q0.shape[:2]
    cand = np.concatenate([np.zeros((m, n_l, 1)), np.ones((m, n_l, 1)),
                           np.minimum(np.maximum(brk, 0.0), 1.0)],
                          axis=-1)
    cand.sort(axis=-1)  # (M, L, C)
    q = q0[:, :, None, :] + cand[..., None] * dq[:, :, None, :]  # (M, L, C, d)
    ex = np.maximum(np.abs(q) - half_sizes[:, None, :], 0.0)
    fp = einsum("mlck,mlk->mlc", ex * np.sign(q), dq)  # F'/2 at the candidates
    pos = fp >= 0.0
    i = np.argmax(pos, axis=-1)[..., None]  # first candidate with F' >= 0 (0 if none)
    none = ~pos[..., -1]  # F'(1) < 0: the minimum is at lam = 1
    i0 = np.maximum(i - 1, 0)
    c0, c1 = np.take_along_axis(cand, i0, -1)[..., 0], np.take_along_axis(cand, i, -1)[..., 0]
    f0, f1 = np.take_along_axis(fp, i0, -1)[..., 0], np.take_along_axis(fp, i, -1)[..., 0]
    den = f1 - f0
    lam = np.where(den > 0.0, c0 - f0 * (c1 - c0) / np.where(den > 0.0, den, 1.0), c1)
    return np.where(none, 1.0, np.minimum(np.maximum(lam, 0.0), 1.0))


class Box(Shape):
    """Box of ``half_sizes`` (d,) [units] centred at ``center`` (d,), rotated by ``euler_deg``.

    euler_deg: (3,) intrinsic xyz [deg] in 3-D; in 2-D (yaw,) or (0, 0, yaw).
    height [units]: only for d = 2, the height of the scene's box (it stands on the floor).
    """

    kind = "box"

    def __init__(self, name: str, center: Sequence[float] | np.ndarray,
                 half_sizes: Sequence[float] | np.ndarray,
                 euler_deg: Sequence[float] | np.ndarray | None = None,
                 margin: float = 0.0, velocity: Sequence[float] | np.ndarray | None = None,
                 height: float = DEFAULT_HEIGHT):
        center = np.asarray(center, dtype=float).reshape(-1)
        super().__init__(name, len(center), margin, velocity)
        self._center = as_vector(center, self.dim, "center")
        h = as_vector(half_sizes, self.dim, "half_sizes")
        for k, hk in enumerate(h):
            positive(hk, f"half_sizes[{k}]")
        self.half_sizes = h
        self.height = positive(height, "height")
        if self.dim == 3:
            self.euler_deg = self._frozen(euler3(euler_deg))
            self.rotation = self._frozen(euler_to_matrix(self.euler_deg))
        else:
            yaw = planar_yaw(euler_deg, "box")
            self.euler_deg = self._frozen([0.0, 0.0, yaw])
            self.rotation = self._frozen(planar_matrix(yaw))

    # ----------------------------------------------------------------- frame helpers
    def _local(self, p: np.ndarray) -> np.ndarray:
        """q (M, d) = R^T (p - c), row by row."""
        return (as_points(p, self.dim) - self._center) @ self.rotation

    def _world_vec(self, v: np.ndarray) -> np.ndarray:
        return v @ self.rotation.T

    def _inside_face(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index k (M,) of the face nearest from inside and the sign (M,) of q_k."""
        k = np.argmax(np.abs(q) - self.half_sizes, axis=1)
        sign = np.where(q[np.arange(len(q)), k] >= 0.0, 1.0, -1.0)
        return k, sign

    # ----------------------------------------------------------------- Obstacle
    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        e = np.abs(self._local(p)) - self.half_sizes
        return (np.linalg.norm(np.maximum(e, 0.0), axis=1)
                + np.minimum(np.max(e, axis=1), 0.0))

    def _nearest_local(self, q: np.ndarray) -> np.ndarray:
        near = np.clip(q, -self.half_sizes, self.half_sizes)
        inside = np.all(np.abs(q) <= self.half_sizes, axis=1)
        if np.any(inside):
            qi = q[inside].copy()
            k, sign = self._inside_face(qi)
            qi[np.arange(len(qi)), k] = sign * self.half_sizes[k]
            near[inside] = qi
        return near

    def nearest_point(self, p: np.ndarray) -> np.ndarray:
        return self._center + self._world_vec(self._nearest_local(self._local(p)))

    def gradient(self, p: np.ndarray) -> np.ndarray:
        q = self._local(p)
        diff = q - np.clip(q, -self.half_sizes, self.half_sizes)
        dist = np.linalg.norm(diff, axis=1)
        g = np.zeros_like(q)
        out = dist > 1e-12  # on the surface up to rounding: the face normal, not noise
        g[out] = diff[out] / dist[out, None]
        if np.any(~out):
            k, sign = self._inside_face(q[~out])
            gi = np.zeros((len(k), self.dim))
            gi[np.arange(len(k)), k] = sign
            g[~out] = gi
        return self._world_vec(g)

    def boundary_samples(self, n_points: int) -> BoundarySamples:
        """3-D: midpoint grids on the 6 faces; 2-D: midpoint rule on the 4 edges.

        The cell size h = sqrt(area / n) (h = perimeter / n) is shared, so points are spread in
        proportion to face area; opposite faces get identical grids.
        """
        h_s = self.half_sizes
        R = self.rotation
        h = (np.sqrt(self.area / max(n_points, 1)) if self.dim == 3
             else self.area / max(n_points, 1))
        parts = []
        for k in range(self.dim):
            others = [j for j in range(self.dim) if j != k]
            for sign in (1.0, -1.0):
                normal = sign * R[:, k]
                face_c = self._center + h_s[k] * normal
                if self.dim == 3:
                    a, b = others
                    eu, ev = 2 * h_s[a] * R[:, a], 2 * h_s[b] * R[:, b]
                    parts.append(quad.rectangle_rule(face_c - 0.5 * (eu + ev), eu, ev,
                                                     normal, h))
                else:
                    t = h_s[others[0]] * R[:, others[0]]
                    parts.append(quad.segment_rule(face_c - t, face_c + t, normal, h))
        return quad.samples(quad.combine(parts))

    @property
    def area(self) -> float:
        """Exact surface area 8 (hx hy + hy hz + hz hx) (3-D) or perimeter 4 (hx + hy) (2-D)."""
        h = self.half_sizes
        if self.dim == 3:
            return 8.0 * (h[0] * h[1] + h[1] * h[2] + h[2] * h[0])
        return 4.0 * (h[0] + h[1])

    @property
    def center(self) -> np.ndarray:
        return self._center

    @property
    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.half_sizes))

    def corners(self) -> np.ndarray:
        """(2^d, d) the box's corners in world coordinates."""
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * self.dim, indexing="ij"))
        signs = signs.reshape(self.dim, -1).T
        return self._center + self._world_vec(signs * self.half_sizes)

    def _shift(self, offset: np.ndarray) -> None:
        self._center = self._frozen(self._center + offset)
