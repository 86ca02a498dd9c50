"""scene: the MJCF model of a scenario (agents, obstacles, floor, lights, cameras, markers)."""

# Imported first: defaults MUJOCO_GL before mujoco / dm_control are imported (see render.gl).
from mjformation.core.gl_env import default_gl_env  # isort: skip

from mjformation.scene.builder import Scene, build_scene, compile_model, scene_extent

__all__ = ["Scene", "build_scene", "compile_model", "default_gl_env", "scene_extent"]
