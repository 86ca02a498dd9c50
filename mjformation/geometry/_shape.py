"""What every concrete shape shares: identity, margin, velocity and rigid translation."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from mjformation.geometry._frames import as_vector, as_velocity, positive
from mjformation.geometry.base import Obstacle

DEFAULT_HEIGHT = 2.0  # [units] extrusion height of a 2-D obstacle's scene geom


class Shape(Obstacle):
    """Common state of the concrete obstacles.

    kind: the scenario's obstacle kind (``sphere``, ``box``, ...); dim: 2 or 3;
    margin [units] >= 0; velocity (dim,) [units/s].
    Subclasses implement ``_shift(offset)``, moving their world-frame arrays in place on a copy.
    """

    kind: ClassVar[str] = ""

    def __init__(self, name: str, dim: int, margin: float,
                 velocity: Sequence[float] | np.ndarray | None):
        if not isinstance(name, str) or not name:
            raise ValueError(f"an obstacle needs a non-empty name, got {name!r}")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        self.name = name
        self.dim = int(dim)
        self.margin = positive(margin, "margin", allow_zero=True)
        self.velocity = as_velocity(velocity, self.dim)

    def translated(self, offset: np.ndarray) -> Shape:
        """A copy moved rigidly by offset (d,) [units]; self is unchanged."""
        new = copy.copy(self)
        new._shift(as_vector(offset, self.dim, "offset"))
        return new

    def at_time(self, t: float) -> Shape:
        """The obstacle at time t [s] for its constant velocity: translated(velocity * t)."""
        return self.translated(self.velocity * float(t))

    def _shift(self, offset: np.ndarray) -> None:
        raise NotImplementedError

    @staticmethod
    def _frozen(a: np.ndarray) -> np.ndarray:
        a = np.array(a, dtype=float)
        a.flags.writeable = False
        return a

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(name={self.name!r}, dim={self.dim}, "
                f"center={np.round(self.center, 6).tolist()})")
