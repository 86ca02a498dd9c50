"""The off-screen GL backend, chosen before anything imports mujoco.

MuJoCo's Python bindings pick their GL context class once, when ``mujoco`` is first imported;
``mjformation/__init__.py`` calls :func:`default_gl_env` first so EGL is the default.
Imports nothing heavy.
"""

from __future__ import annotations

import os
import sys

DEFAULT_BACKEND = "egl"
PLATFORM_OF = {"egl": "egl", "osmesa": "osmesa"}  # PYOPENGL_PLATFORM each backend needs


def default_gl_env() -> str:
    """Set ``MUJOCO_GL`` to ``egl`` if unset and ``PYOPENGL_PLATFORM`` to match; return it.

    A mismatched ``PYOPENGL_PLATFORM`` (e.g. ``egl`` with ``MUJOCO_GL=osmesa``) makes MuJoCo's
    import fail, so it is corrected while PyOpenGL is not yet imported.
    """
    backend = os.environ.setdefault("MUJOCO_GL", DEFAULT_BACKEND).strip().lower()
    platform = PLATFORM_OF.get(backend)
    if platform and "OpenGL" not in sys.modules:
        os.environ["PYOPENGL_PLATFORM"] = platform
    return backend
