"""Obstacles from the scenario's :class:`ObstacleConfig` entries.

One config becomes one obstacle, except a ``trench``, which becomes its two walls
f"{name}_left" and f"{name}_right" (:func:`mjformation.geometry.trench.trench_walls`).
Bad values raise :class:`ScenarioError` naming the key path (``obstacles.<index>.<key>``).
"""

from __future__ import annotations

from collections.abc import Iterable

from mjformation.core.config import OBSTACLE_KINDS, ObstacleConfig
from mjformation.core.errors import ScenarioError
from mjformation.core.paths import asset_path
from mjformation.core.validation import as_vector, key_path
from mjformation.geometry.base import Obstacle
from mjformation.geometry.box import Box
from mjformation.geometry.capsule import Capsule
from mjformation.geometry.cylinder import Cylinder
from mjformation.geometry.mesh import ConvexMesh, load_vertices
from mjformation.geometry.point import PointObstacle
from mjformation.geometry.sphere import Sphere
from mjformation.geometry.trench import trench_walls


def from_config(cfg: ObstacleConfig, dim: int, key: str = "obstacles",
                file: str | None = None) -> list[Obstacle]:
    """The obstacle(s) (a list: a trench gives two walls) of one scenario entry in d = dim;
    ``key``: the entry's key path (``obstacles.<index>``) for errors."""

    def _key(field: str = "") -> str:
        return key_path(key, field) if field else key

    def _check_vector(field: str, allow_empty: bool) -> None:
        as_vector(getattr(cfg, field), dim, file, _key(field), allow_empty=allow_empty)

    if dim not in (2, 3):
        raise ScenarioError("dim must be 2 or 3", file, "agents.dim", dim)
    if cfg.kind not in OBSTACLE_KINDS:
        raise ScenarioError(f"unknown obstacle kind; allowed: {', '.join(OBSTACLE_KINDS)}",
                            file, _key("kind"), cfg.kind)
    _check_vector("center", allow_empty=False)
    _check_vector("velocity", allow_empty=True)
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
                                    file, _key("half_sizes"), cfg.half_sizes)
            return [Box(cfg.name, cfg.center, half, cfg.euler_deg, height=height, **common)]
        if cfg.kind == "capsule":
            return [Capsule(cfg.name, cfg.center, cfg.radius, cfg.half_length, cfg.euler_deg,
                            **common)]
        if cfg.kind == "trench":
            _check_vector("direction", allow_empty=False)
            return list(trench_walls(cfg.name, cfg.center, cfg.direction, cfg.gap,
                                     cfg.wall_length, cfg.wall_thickness, cfg.height,
                                     **common))
        # mesh: a file inside the asset folders (core.paths.asset_path), read by trimesh
        try:
            path = asset_path(cfg.file)
            return [ConvexMesh(cfg.name, load_vertices(path), cfg.center, cfg.scale,
                               cfg.euler_deg, file=path, **common)]
        except (OSError, ValueError) as err:  # not found, outside assets, unreadable, flat
            raise ScenarioError(str(err), file, _key("file"), cfg.file) from None
    except ScenarioError:
        raise
    except ValueError as err:
        raise ScenarioError(f"obstacle {cfg.name!r}: {err}", file, _key()) from None


def obstacles_from_configs(configs: Iterable[ObstacleConfig], dim: int,
                           file: str | None = None) -> list[Obstacle]:
    """All obstacles of a scenario, in file order (trench walls left then right).

    Names must be unique (they become MJCF geom names).
    """
    out: list[Obstacle] = []
    for i, cfg in enumerate(configs):
        out.extend(from_config(cfg, dim, f"obstacles.{i}", file))
    names = [o.name for o in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError("obstacle names must be unique", file, "obstacles", dup)
    return out
