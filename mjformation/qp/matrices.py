"""A QP as plain matrices, the form every QP controller can hand out for tests and benches."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class QpMatrices:
    """A QP in OSQP form: minimise 1/2 z'Pz + q'z subject to l <= A z <= u.

    P (n, n): the upper triangle of the (symmetric, positive semi-definite) cost Hessian;
    q (n,); A (m, n): the constraint rows; l, u (m,): their bounds (+-inf: no bound; l = u:
    an equality row).
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
