"""mjformation: multi-agent formation control with obstacle avoidance in MuJoCo."""

import os as _os

# MuJoCo picks its GL backend when first imported: default to off-screen EGL before any
# submodule (or a user's script) imports mujoco.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
