"""Obstacles from the scenario's :class:`ObstacleConfig` entries.

One config becomes one obstacle, except a ``trench``, which becomes its two walls
f"{name}_left" and f"{name}_right" (:func:`mjformation.geometry.trench.trench_walls`).
Bad values raise :class:`ScenarioError` naming the obstacle and the key.
"""

from __future__ import annotations

from collections.abc import Iterable

from mjformation.core.config import OBSTACLE_KINDS, ObstacleConfig
from mjformation.core.errors import ScenarioError
from mjformation.core.paths import asset_path, assets_dir
from mjformation.geometry.base import Obstacle
from mjformation.geometry.box import Box
from mjformation.geometry.capsule import Capsule
from mjformation.geometry.cylinder import Cylinder
from mjformation.geometry.mesh import ConvexMesh
from mjformation.geometry.point import PointObstacle
from mjformation.geometry.sphere import Sphere
from mjformation.geometry.trench import trench_walls


def _key(cfg: ObstacleConfig, field: str = "") -> str:
    return f"obstacles[{cfg.name}]" + (f".{field}" if field else "")


def _check_vector(cfg: ObstacleConfig, field: str, dim: int, allow_empty: bool) -> None:
    value = getattr(cfg, field)
    if allow_empty and len(value) == 0:
        return
    if len(value) != dim:
        raise ScenarioError(f"must have {dim} components in a {dim}-D scene",
                            key=_key(cfg, field), value=value)


def from_config(cfg: ObstacleConfig, dim: int) -> list[Obstacle]:
    """The obstacle(s) (a list: a trench gives two walls) of one scenario entry in d = dim."""
    if dim not in (2, 3):
        raise ScenarioError("dim must be 2 or 3", key="agents.dim", value=dim)
    if cfg.kind not in OBSTACLE_KINDS:
        raise ScenarioError(f"unknown obstacle kind; allowed: {', '.join(OBSTACLE_KINDS)}",
                            key=_key(cfg, "kind"), value=cfg.kind)
    _check_vector(cfg, "center", dim, allow_empty=False)
    _check_vector(cfg, "velocity", dim, allow_empty=True)
    common = dict(margin=cfg.margin, velocity=cfg.velocity or None)
    try:
        if cfg.kind == "sphere":
            return [Sphere(cfg.name, cfg.center, cfg.radius, height=cfg.height, **common)]
        if cfg.kind == "point":
            return [PointObstacle(cfg.name, cfg.center, cfg.radius, height=cfg.height,
                                  **common)]
        if cfg.kind == "cylinder":
            return [Cylinder(cfg.name, cfg.center, cfg.radius, cfg.height, cfg.euler_deg,
                             **common)]
        if cfg.kind == "box":
            half, height = cfg.half_sizes, cfg.height
            if dim == 2 and len(half) == 3:  # a 3-D box in a 2-D scene: z half size = height/2
                half, height = half[:2], 2.0 * float(half[2])
            if len(half) != dim:
                raise ScenarioError(f"a box needs {dim} half sizes in a {dim}-D scene",
                                    key=_key(cfg, "half_sizes"), value=cfg.half_sizes)
            return [Box(cfg.name, cfg.center, half, cfg.euler_deg, height=height, **common)]
        if cfg.kind == "capsule":
            return [Capsule(cfg.name, cfg.center, cfg.radius, cfg.half_length, cfg.euler_deg,
                            **common)]
        if cfg.kind == "trench":
            _check_vector(cfg, "direction", dim, allow_empty=False)
            return list(trench_walls(cfg.name, cfg.center, cfg.direction, cfg.gap,
                                     cfg.wall_length, cfg.wall_thickness, cfg.height,
                                     **common))
        # mesh
        try:
            path = asset_path(cfg.file)
        except FileNotFoundError as err:
            raise ScenarioError(f"{err} (relative names are looked up in {assets_dir()})",
                                key=_key(cfg, "file"), value=cfg.file) from None
        return [ConvexMesh.from_file(cfg.name, path, cfg.center, cfg.scale, cfg.euler_deg,
                                     **common)]
    except ScenarioError:
        raise
    except ValueError as err:
        raise ScenarioError(str(err), key=_key(cfg)) from None


def obstacles_from_configs(configs: Iterable[ObstacleConfig], dim: int) -> list[Obstacle]:
    """All obstacles of a scenario, in file order (trench walls left then right).

    Names must be unique (they become MJCF geom names).
    """
    out: list[Obstacle] = []
    for cfg in configs:
        out.extend(from_config(cfg, dim))
    names = [o.name for o in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError("obstacle names must be unique", key="obstacles", value=dup)
    return out
