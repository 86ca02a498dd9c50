"""Small numeric helpers shared by the hot paths.

``einsum``: numpy's C einsum core, the same function as ``np.einsum`` without its Python
wrapper (~1 us per call, most of the cost on the controllers' (N, d) arrays; results are bit
for bit equal). It lives in numpy's private ``numpy._core.multiarray``; other numpy layouts fall
back to ``np.einsum``.
"""

from __future__ import annotations

import numpy as np

try:
    from numpy._core.multiarray import c_einsum as einsum
except ImportError:  # pragma: no cover - other numpy layouts
    einsum = np.einsum

__all__ = ["einsum"]
