"""Generate assets/rock.stl: a small convex "rock" for the mesh obstacle (deterministic).

24 points on a lumpy ellipsoid (semi-axes about 1.0 x 0.8 x 0.6 [units]) drawn from a fixed
seed; their convex hull (qhull via trimesh), moved so its centre of mass is the origin, saved
as binary STL. Run: python assets/make_rock.py
"""

from pathlib import Path

import numpy as np
import trimesh

SEED = 20240607
N_POINTS = 24
SEMI_AXES = np.array([1.0, 0.8, 0.6])


def make_rock() -> trimesh.Trimesh:
    rng = np.random.default_rng(SEED)
    u = rng.normal(size=(N_POINTS, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    radius = rng.uniform(0.85, 1.0, size=(N_POINTS, 1))  # lumps
    hull = trimesh.convex.convex_hull(u * radius * SEMI_AXES)
    hull.apply_translation(-hull.center_mass)
    return hull


if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "rock.stl"
    rock = make_rock()
    rock.export(out)
    print(f"{out}: {len(rock.vertices)} vertices, {len(rock.faces)} faces, "
          f"volume {rock.volume:.4f}, area {rock.area:.4f}")
