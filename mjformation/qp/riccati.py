"""The discrete algebraic Riccati equation, for LQR gains and terminal costs."""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """Discrete LQR: (K (m, n), P (n, n)) with u = -K x and optimal cost x0' P x0."""
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P
