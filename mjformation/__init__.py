"""mjformation: multi-agent formation control with obstacle avoidance in MuJoCo."""

from mjformation.core.gl_env import default_gl_env as _default_gl_env

# MuJoCo picks its GL backend when first imported: default to off-screen EGL before any
# submodule (or a user's script) imports mujoco.
_default_gl_env()

__version__ = "0.1.0"
