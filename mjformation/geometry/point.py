"""Point obstacle: the point charge s_l of the H-infinity potential P = rho / |x - s_l| (eq. 23).

Geometrically it is a sphere (disc in 2-D) of a small ``radius`` >= 0 around ``center`` = s_l,
so clearances and barriers treat it like any other obstacle. Controllers that use the point
potential read ``center``; a uniformly charged sphere acts outside exactly like the point
charge at its centre (Gauss), so the surface quadrature of a radius > 0 also gives eq. (25).
With radius 0 the boundary has zero measure: ``boundary_samples`` is the centre with weight 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjformation.geometry import _quadrature as quad
from mjformation.geometry._frames import positive
from mjformation.geometry._shape import DEFAULT_HEIGHT
from mjformation.geometry.base import BoundarySamples
from mjformation.geometry.sphere import Sphere


class PointObstacle(Sphere):
    """A point obstacle at ``center`` (d,) with a (possibly zero) physical ``radius`` [units]."""

    kind = "point"

    def __init__(self, name: str, center: Sequence[float] | np.ndarray, radius: float = 0.0,
                 margin: float = 0.0, velocity: Sequence[float] | np.ndarray | None = None,
                 height: float = DEFAULT_HEIGHT):
        super().__init__(name, center, radius, margin, velocity, height)

    @staticmethod
    def _check_radius(radius: float) -> float:
        return positive(radius, "radius", allow_zero=True)

    @property
    def point(self) -> np.ndarray:
        """(d,) the point charge s_l."""
        return self.center

    def boundary_samples(self, n_points: int) -> BoundarySamples:
        if self.radius == 0.0:
            normal = np.zeros((1, self.dim))
            normal[0, 0] = 1.0
            return quad.samples((self.center[None, :], normal, np.zeros(1)))
        return super().boundary_samples(n_points)
