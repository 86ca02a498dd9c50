"""Obstacle geometry: exact signed distances, gradients, nearest points, tangent half-spaces
and boundary quadrature, for spheres, boxes, cylinders, capsules, convex meshes and point
obstacles, in d = 2 (the xy cross-section) or d = 3.

Build a scene's obstacles with :func:`obstacles_from_configs`; place them in MuJoCo with
:func:`mjcf_geom_spec`.
"""

from mjformation.geometry.assets import ASSETS_DIR, asset_path
from mjformation.geometry.base import BoundarySamples, Obstacle
from mjformation.geometry.box import Box
from mjformation.geometry.capsule import Capsule
from mjformation.geometry.cylinder import Cylinder
from mjformation.geometry.factory import from_config, obstacles_from_configs
from mjformation.geometry.mesh import ConvexMesh
from mjformation.geometry.mjcf import POINT_MARKER_RADIUS, mjcf_geom_spec
from mjformation.geometry.point import PointObstacle
from mjformation.geometry.queries import min_clearance, signed_distances
from mjformation.geometry.sphere import Sphere
from mjformation.geometry.trench import trench_walls

__all__ = [
    "ASSETS_DIR",
    "POINT_MARKER_RADIUS",
    "BoundarySamples",
    "Box",
    "Capsule",
    "ConvexMesh",
    "Cylinder",
    "Obstacle",
    "PointObstacle",
    "Sphere",
    "asset_path",
    "from_config",
    "mjcf_geom_spec",
    "min_clearance",
    "obstacles_from_configs",
    "signed_distances",
    "trench_walls",
]
