"""Convex mesh obstacle: the convex hull of a (scaled, rotated, translated) vertex set.

World vertices w = center + R (scale * v) for the file's vertices v, with R from MuJoCo's
intrinsic xyz ``euler_deg`` [deg]: the same placement as a MuJoCo mesh geom at pos = center,
euler = euler_deg, with mesh scale = scale (MuJoCo collides with the convex hull too).

3-D: the obstacle is the hull polyhedron (triangles, via trimesh / qhull); 2-D: the convex
hull of the world vertices projected on xy, a convex polygon. Distances, gradients and nearest
points are exact for the hull (see :mod:`mjformation.geometry._polytope`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from mjformation.core.paths import asset_path
from mjformation.geometry import _quadrature as quad
from mjformation.geometry._frames import as_points, as_vector, euler3, euler_to_matrix, positive
from mjformation.geometry._polytope import polytope_query
from mjformation.geometry._shape import Shape
from mjformation.geometry.base import BoundarySamples


def load_vertices(file: str | Path) -> np.ndarray:
    """The vertices (V, 3) of a mesh file (any format trimesh reads: STL, OBJ, PLY, ...).

    Raises ValueError (naming the file) for a file trimesh cannot read or one without at
    least 4 finite vertices.
    """
    try:
        mesh = trimesh.load(str(file), force="mesh")
        vertices = np.asarray(mesh.vertices, dtype=float)
    except Exception as err:  # noqa: BLE001  (a garbage file fails in many ways inside trimesh)
        raise ValueError(f"cannot read mesh file {Path(file).name}: {type(err).__name__}: "
                         f"{err}") from None
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise ValueError(f"mesh file {Path(file).name} has no usable vertices "
                         f"(got {vertices.shape})")
    if not np.all(np.isfinite(vertices)) or np.abs(vertices).max() > 1e6:
        raise ValueError(f"mesh file {Path(file).name} has vertices that are not finite or "
                         "beyond 1e6 in magnitude")
    return vertices


def _spans_volume(points: np.ndarray) -> bool:
    """Whether ``points`` (V, 3) are not all (nearly) on one plane, line or point."""
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    return bool(sv[0] > 0 and sv[-1] > 1e-9 * sv[0])


class ConvexMesh(Shape):
    """Convex hull of ``vertices`` (V, 3) [file units], scaled, rotated and moved to ``center``.

    vertices: an array, or a mesh file name (absolute or under assets/) loaded with trimesh.
    center: (d,) where the file's origin goes; in 2-D the scene places the mesh so that its
    lowest vertex rests on the floor (``base_height``). file: the source file, if any (for
    the scene builder). ``center`` (the property) is the hull's centroid, not the origin.
    """

    kind = "mesh"

    def __init__(self, name: str, vertices: np.ndarray | str | Path,
                 center: Sequence[float] | np.ndarray,
                 scale: float = 1.0, euler_deg: Sequence[float] | np.ndarray | None = None,
                 margin: float = 0.0, velocity: Sequence[float] | np.ndarray | None = None,
                 file: str | Path | None = None):
        center = np.asarray(center, dtype=float).reshape(-1)
        super().__init__(name, len(center), margin, velocity)
        self.position = as_vector(center, self.dim, "center")
        self.scale = positive(scale, "scale")
        self.euler_deg = self._frozen(euler3(euler_deg))
        self.rotation = self._frozen(euler_to_matrix(self.euler_deg))
        if isinstance(vertices, (str, Path)):  # a mesh file: absolute or under assets/
            file = asset_path(vertices)
            vertices = load_vertices(file)
        self.file = None if file is None else str(file)
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"mesh vertices must have shape (V, 3), got {v.shape}")
        self.local_vertices = self._frozen(v)
        body = self.scale * v @ self.rotation.T  # rotated, scaled, about the origin
        # lowest point of the 2-D scene's mesh at z = 0: its origin stands at this height
        self.base_height = float(-body[:, 2].min())
        if self.dim == 3:
            self._build_polyhedron(body + self.position)
        else:
            self._build_polygon(body[:, :2] + self.position)

    @classmethod
    def from_file(cls, name: str, file: str | Path, center: Sequence[float] | np.ndarray,
                  scale: float = 1.0, euler_deg: Sequence[float] | np.ndarray | None = None,
                  margin: float = 0.0,
                  velocity: Sequence[float] | np.ndarray | None = None) -> ConvexMesh:
        """Load the vertices of ``file`` (absolute, or relative to assets/) with trimesh."""
        path = asset_path(file)
        return cls(name, load_vertices(path), center, scale, euler_deg, margin, velocity,
                   file=path)

    def _build_polyhedron(self, world: np.ndarray) -> None:
        flat = ValueError("mesh vertices span no volume (a flat or degenerate mesh; a 3-D "
                          "scene needs a solid)")
        if not _spans_volume(world):  # before qhull: trimesh's repair of a flat hull fails
            raise flat
        hull = trimesh.convex.convex_hull(world)
        if not hull.is_volume or hull.volume <= 1e-12:
            raise flat
        self._facets = self._frozen(hull.vertices[hull.faces])  # (F, 3, 3)
        self._normals = self._frozen(hull.face_normals)
        self._offsets = self._frozen(np.einsum("fd,fd->f", self._normals, self._facets[:, 0]))
        self._centroid = self._frozen(hull.center_mass)
        self._area = float(hull.area)
        self.hull_vertices = self._frozen(hull.vertices)

    def _build_polygon(self, xy: np.ndarray) -> None:
        try:
            hull = ConvexHull(xy)  # 2-D: vertices in counter-clockwise order
        except Exception:  # noqa: BLE001  (scipy's QhullError: all points on one line)
            raise ValueError("mesh vertices span no area in the xy plane (a 2-D scene "
                             "uses the mesh's outline from above)") from None
        poly = xy[hull.vertices]
        nxt = np.roll(poly, -1, axis=0)
        edge = nxt - poly
        length = np.linalg.norm(edge, axis=1)
        normals = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / length[:, None]
        self._facets = self._frozen(np.stack([poly, nxt], axis=1))  # (K, 2, 2)
        self._normals = self._frozen(normals)
        self._offsets = self._frozen(np.einsum("fd,fd->f", normals, poly))
        cross = poly[:, 0] * nxt[:, 1] - nxt[:, 0] * poly[:, 1]  # shoelace
        area = 0.5 * cross.sum()
        self._centroid = self._frozen(((poly + nxt) * cross[:, None]).sum(0) / (6.0 * area))
        self._area = float(length.sum())
        self.hull_vertices = self._frozen(poly)

    def _query(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return polytope_query(as_points(p, self.dim), self._facets, self._normals, self._offsets)

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        return self._query(p)[0]

    def nearest_point(self, p: np.ndarray) -> np.ndarray:
        return self._query(p)[1]

    def gradient(self, p: np.ndarray) -> np.ndarray:
        return self._query(p)[2]

    def halfspace(self, p: np.ndarray, inflate: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`Obstacle.halfspace`, from one polytope query instead of two."""
        _, q, n = self._query(p)
        return n, np.einsum("md,md->m", n, q) + inflate

    def boundary_samples(self, n_points: int) -> BoundarySamples:
        """3-D: centroids of the uniformly subdivided hull triangles, weights = their areas;
        2-D: per-edge midpoint rule on the hull polygon."""
        n = max(n_points, 1)
        if self.dim == 3:
            return quad.samples(quad.triangle_rule(self._facets, self._normals,
                                                   np.sqrt(self._area / n)))
        return quad.samples(quad.polygon_rule(self.hull_vertices, self._area / n))

    @property
    def area(self) -> float:
        """Exact hull surface area (3-D) or hull perimeter (2-D)."""
        return self._area

    @property
    def center(self) -> np.ndarray:
        return self._centroid

    @property
    def bounding_radius(self) -> float:
        return float(np.max(np.linalg.norm(self.hull_vertices - self._centroid, axis=1)))

    def _shift(self, offset: np.ndarray) -> None:
        self.position = self._frozen(self.position + offset)
        self._facets = self._frozen(self._facets + offset)
        self._offsets = self._frozen(self._offsets + self._normals @ offset)
        self._centroid = self._frozen(self._centroid + offset)
        self.hull_vertices = self._frozen(self.hull_vertices + offset)
