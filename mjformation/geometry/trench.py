"""A trench: two parallel box walls with a passage of width ``gap`` between their inner faces.

The passage runs along the unit ``direction`` u through ``center`` c. With the in-plane
normal n (2-D: u turned +90 deg; 3-D: the horizontal e_z x u / |e_z x u|), the wall centres are

    c +/- (gap / 2 + wall_thickness / 2) n

("left" is +n, on the left of a traveller going along u), each wall a box of half sizes
(wall_length / 2, wall_thickness / 2, height / 2) in its frame (u, n, u x n). In 3-D the walls
are centred on ``center`` (give it z = height / 2 to stand them on the floor); in 2-D they are
rectangles whose scene boxes stand on the floor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjformation.geometry._frames import as_vector, matrix_to_euler, positive
from mjformation.geometry._shape import DEFAULT_HEIGHT
from mjformation.geometry.box import Box


def trench_frame(direction: Sequence[float] | np.ndarray, dim: int) -> tuple[np.ndarray, ...]:
    """(u, n) unit passage direction and unit wall normal (each (dim,)), plus in 3-D w = u x n."""
    u = as_vector(direction, dim, "direction")
    norm = float(np.linalg.norm(u))
    if norm < 1e-12:
        raise ValueError("direction must be a non-zero vector")
    u = u / norm
    if dim == 2:
        return u, np.array([-u[1], u[0]])
    n = np.cross([0.0, 0.0, 1.0], u)
    if np.linalg.norm(n) < 1e-9:  # a vertical passage: pick the walls' normal along y
        n = np.array([0.0, 1.0, 0.0]) - u * u[1]
    n = n / np.linalg.norm(n)
    return u, n, np.cross(u, n)


def trench_walls(name: str, center: Sequence[float] | np.ndarray,
                 direction: Sequence[float] | np.ndarray, gap: float, wall_length: float,
                 wall_thickness: float, height: float = DEFAULT_HEIGHT, margin: float = 0.0,
                 velocity: Sequence[float] | np.ndarray | None = None) -> tuple[Box, Box]:
    """The two walls (f"{name}_left", f"{name}_right") of a trench, as :class:`Box` es."""
    c = np.asarray(center, dtype=float).reshape(-1)
    dim = len(c)
    gap = positive(gap, "gap")
    wall_length = positive(wall_length, "wall_length")
    wall_thickness = positive(wall_thickness, "wall_thickness")
    height = positive(height, "height")
    frame = trench_frame(direction, dim)
    u, n = frame[0], frame[1]
    if dim == 2:
        euler = (0.0, 0.0, float(np.degrees(np.arctan2(u[1], u[0]))))
        half = (0.5 * wall_length, 0.5 * wall_thickness)
    else:
        euler = tuple(matrix_to_euler(np.column_stack(frame)))
        half = (0.5 * wall_length, 0.5 * wall_thickness, 0.5 * height)
    offset = (0.5 * gap + 0.5 * wall_thickness) * n
    walls = tuple(Box(f"{name}_{side}", c + sign * offset, half, euler, margin, velocity,
                      height) for side, sign in (("left", 1.0), ("right", -1.0)))
    return walls[0], walls[1]
