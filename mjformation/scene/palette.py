"""Agent colours shared by the MJCF scene, the video overlays and the matplotlib plots.

The first ten are matplotlib's ``tab10`` (distinct and colour-blind tolerant); beyond ten the
hues follow the golden-ratio sequence h_k = (0.61803 k) mod 1 so neighbours stay distinct for
any N. Kept free of matplotlib so building a scene does not import it.
"""

from __future__ import annotations

import colorsys

import numpy as np

_TAB10 = np.array([
    [0.122, 0.467, 0.706], [1.000, 0.498, 0.055], [0.173, 0.627, 0.173],
    [0.839, 0.153, 0.157], [0.580, 0.404, 0.741], [0.549, 0.337, 0.294],
    [0.890, 0.467, 0.761], [0.498, 0.498, 0.498], [0.737, 0.741, 0.133],
    [0.090, 0.745, 0.812],
])
_GOLDEN = 0.6180339887498949


def agent_colors(n: int, alpha: float = 1.0) -> np.ndarray:
    """(n, 4) RGBA colours in [0, 1], colour i for agent i."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    rgb = np.empty((n, 3))
    k = min(n, len(_TAB10))
    rgb[:k] = _TAB10[:k]
    for i in range(k, n):  # only for N > 10, once per scene
        rgb[i] = colorsys.hsv_to_rgb((0.07 + _GOLDEN * i) % 1.0, 0.75, 0.85)
    return np.hstack([rgb, np.full((n, 1), alpha)])
