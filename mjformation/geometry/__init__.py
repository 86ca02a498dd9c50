"""Obstacle geometry: exact signed distances, gradients, nearest points, tangent half-spaces
and boundary quadrature, for spheres, boxes, cylinders, capsules, convex meshes and point
obstacles, in d = 2 (the xy cross-section) or d = 3.

A scenario's obstacles are built by :func:`mjformation.scenario.obstacles.obstacles_from_configs`;
:func:`mjcf_geom_spec` places them in MuJoCo.
"""

from mjformation.geometry.base import BoundarySamples, Obstacle
from mjformation.geometry.box import Box
from mjformation.geometry.capsule import Capsule
from mjformation.geometry.cylinder import Cylinder
from mjformation.geometry.mesh import ConvexMesh
from mjformation.geometry.mjcf import POINT_MARKER_RADIUS, mjcf_geom_spec
from mjformation.geometry.point import PointObstacle
from mjformation.geometry.queries import min_clearance, signed_distances
from mjformation.geometry.sphere import Sphere
from mjformation.geometry.trench import trench_walls

__all__ = [
    "POINT_MARKER_RADIUS",
    "BoundarySamples",
    "Box",
    "Capsule",
    "ConvexMesh",
    "Cylinder",
    "Obstacle",
    "PointObstacle",
    "Sphere",
    "mjcf_geom_spec",
    "min_clearance",
    "signed_distances",
    "trench_walls",
]
