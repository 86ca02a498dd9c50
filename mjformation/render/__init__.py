"""Rendering: off-screen MP4 videos with overlays, and matplotlib plots of a run.

Attributes are imported lazily (PEP 562) so that ``import mjformation.render.gl`` can choose
the GL backend before anything imports mujoco (see :mod:`mjformation.render.gl`).
"""

from __future__ import annotations

import importlib
from typing import Any

from mjformation.core.gl_env import default_gl_env
from mjformation.render.gl import check_gl

__all__ = ["VideoRecorder", "agent_colors", "check_gl", "default_gl_env", "formation_links",
           "plot_run"]

_LAZY = {
    "VideoRecorder": "mjformation.render.video",
    "plot_run": "mjformation.render.plots",
    "formation_links": "mjformation.render.overlays",
    "agent_colors": "mjformation.scene.palette",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mjformation.render' has no attribute {name!r}")
