"""Argument checking and rotations shared by the shapes.

Rotations follow MuJoCo's ``euler`` attribute with the default ``eulerseq="xyz"``: lower-case
axes rotate with the frame (intrinsic), so R = Rx(a) Ry(b) Rz(c) for euler = (a, b, c) [deg],
and a world point is x = center + R x_local. (scipy spells the same sequence ``"XYZ"``.)
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def as_points(p: np.ndarray, dim: int) -> np.ndarray:
    """Query points as a float array (M, dim); a single point (dim,) becomes (1, dim)."""
    p = np.atleast_2d(np.asarray(p, dtype=float))
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"query points must have shape (M, {dim}), got {p.shape}")
    return p


def as_vector(v: Sequence[float] | np.ndarray, dim: int, what: str) -> np.ndarray:
    """A read-only float vector (dim,), checked for length and finiteness."""
    out = np.array(v, dtype=float).reshape(-1)
    if out.shape != (dim,):
        raise ValueError(f"{what} must have {dim} components, got {out.shape[0]}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{what} must be finite, got {out.tolist()}")
    out.flags.writeable = False
    return out


def as_velocity(v: Sequence[float] | np.ndarray | None, dim: int) -> np.ndarray:
    """Constant translation velocity (dim,) [units/s]; None or empty means static."""
    if v is None or len(v) == 0:
        v = np.zeros(dim)
    return as_vector(v, dim, "velocity")


def positive(x: float, what: str, allow_zero: bool = False) -> float:
    x = float(x)
    if not np.isfinite(x) or x < 0.0 or (x == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{what} must be {bound}, got {x}")
    return x


def euler3(euler_deg: Sequence[float] | np.ndarray | None) -> np.ndarray:
    """Euler angles (3,) [deg]; None or empty means no rotation."""
    if euler_deg is None or len(euler_deg) == 0:
        return np.zeros(3)
    e = np.array(euler_deg, dtype=float).reshape(-1)
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise ValueError(f"euler_deg must be 3 finite angles [deg] (xyz), got {list(e)}")
    return e


def planar_yaw(euler_deg: Sequence[float] | np.ndarray | None, shape: str) -> float:
    """The z angle [deg] of a 2-D shape: euler_deg is (yaw,) or (0, 0, yaw).

    A 2-D scene is the xy cross-section, so a tilt about x or y has no planar meaning and
    is refused rather than silently dropped.
    """
    if euler_deg is None or len(euler_deg) == 0:
        return 0.0
    e = np.array(euler_deg, dtype=float).reshape(-1)
    if e.shape == (1,):
        return float(e[0])
    e = euler3(e)
    if abs(e[0]) > 1e-12 or abs(e[1]) > 1e-12:
        raise ValueError(f"a 2-D {shape} rotates only about z: euler_deg must be (0, 0, yaw) "
                         f"or (yaw,), got {e.tolist()}")
    return float(e[2])


def euler_to_matrix(euler_deg: Sequence[float] | np.ndarray) -> np.ndarray:
    """R (3, 3) = Rx(a) Ry(b) Rz(c) for MuJoCo's intrinsic xyz euler (a, b, c) [deg]."""
    return Rotation.from_euler("XYZ", euler3(euler_deg), degrees=True).as_matrix()


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """MuJoCo intrinsic-xyz euler angles (3,) [deg] of a rotation matrix (3, 3).

    At gimbal lock (middle angle +/- 90 deg, e.g. a capsule lying along x) the split between
    the first and third angle is arbitrary; scipy's choice still reproduces R exactly.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        return Rotation.from_matrix(R).as_euler("XYZ", degrees=True)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) (4,) of a rotation matrix (3, 3)."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def planar_matrix(yaw_deg: float) -> np.ndarray:
    """R (2, 2): rotation by yaw [deg] about z."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return np.array([[c, -s], [s, c]])


def unit_rows(v: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of v (M, d) scaled to unit length, and their norms (M,).

    Rows of (near) zero length, where the direction is undefined (e.g. the centre of a
    sphere), get ``fallback`` (d,) so callers always receive a unit vector.
    """
    norm = np.linalg.norm(v, axis=1)
    safe = norm > 1e-12
    out = np.empty_like(v)
    out[safe] = v[safe] / norm[safe, None]
    out[~safe] = fallback
    return out, norm
