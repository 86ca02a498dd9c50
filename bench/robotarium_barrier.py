"""Robotarium's single-integrator barrier certificate, reimplemented for bench/bench_filter.py.

This module reimplements ``rps.utilities.barrier_certificates.create_si_barrier_certificate``
of the Robotarium Python simulator (rps v2, https://github.com/robotarium/
robotarium_python_simulator) from its published formulation, so the bench can run it without
the package: the same QP, the same solver (``cvxopt.solvers.qp``) and the same solver
options. Per call, for states x (2, N) [m] and nominal velocities dxi (2, N) [m/s]:

    minimise  |v - dxi|^2    (H = 2 I, f = -2 dxi stacked agent by agent)
    s.t.      -2 (x_i - x_j)' (v_i - v_j) <= gain h_ij^3,  h_ij = |x_i - x_j|^2 - ds^2,
              for every pair i < j (continuous-time CBF, no dt);
              the magnitude limit as an octagon per agent: c_k' v_i <= b_k for the eight
              unit normals c_k at multiples of 45 deg, b = limit for the first (+x) row and
              limit cos(pi / 8) for the other seven (as rps writes them);

dense G (comb(N, 2) + 8 N rows, 2 N columns), cvxopt options show_progress False, reltol
1e-2, feastol 1e-2, maxiters 50; a solve that does not end ``optimal`` (or raises) returns
zero velocities, as rps does (it also warns).

The Robotarium simulator's licence:

MIT License

Copyright (c) 2017 Robotarium Organization

Permission is hereby granted, free of charge, to any person obtaining a copy
of this software and associated documentation files (the "Software"), to deal
in the Software without restriction, including without limitation the rights
to use, copy, modify, merge, publish, distribute, sublicense, and/or sell
copies of the Software, and to permit persons to whom the Software is
furnished to do so, subject to the following conditions:

The above copyright notice and this permission notice shall be included in all
copies or substantial portions of the Software.

THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR
IMPLIED, INCLUDING BUT NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY,
FITNESS FOR A PARTICULAR PURPOSE AND NONINFRINGEMENT. IN NO EVENT SHALL THE
AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES OR OTHER
LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM,
OUT OF OR IN CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE
SOFTWARE.
"""

from __future__ import annotations

import numpy as np
from cvxopt import matrix, solvers, sparse

CVXOPT_OPTIONS = {"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50}


def _octagon(limit: float) -> tuple[np.ndarray, np.ndarray]:
    """(C (8, 2), b (8,)): the magnitude rows c_k' v <= b_k, in rps's order."""
    s = 1.0 / np.sqrt(2.0)
    C = np.array([[1, 0], [s, s], [0, 1], [-s, s], [-1, 0], [-s, -s], [0, -1], [s, -s]])
    b = np.full(8, limit * np.cos(np.pi / 8))
    b[0] = limit  # rps bounds its first (+x) row by the limit itself
    return C, b


def create_si_barrier_certificate(safety_radius: float = 0.15, barrier_gain: float = 100.0,
                                  magnitude_limit: float = 0.2):
    """f(dxi (2, N), x (2+, N)) -> safe velocities (2, N), as rps's function of this name."""
    C, cb = _octagon(magnitude_limit)

    def barrier_certificate(dxi: np.ndarray, x: np.ndarray) -> np.ndarray:
        N = dxi.shape[1]
        if N < 2:
            return dxi
        xp = np.asarray(x, float)[:2, :]
        n_pairs = N * (N - 1) // 2
        A = np.zeros((n_pairs + 8 * N, 2 * N))
        b = np.zeros(n_pairs + 8 * N)
        row = 0
        for i in range(N - 1):  # rps's loops, row by row
            for j in range(i + 1, N):
                diff = xp[:, i] - xp[:, j]
                h = float(diff @ diff) - safety_radius ** 2
                A[row, 2 * i: 2 * i + 2] = -2.0 * diff
                A[row, 2 * j: 2 * j + 2] = 2.0 * diff
                b[row] = barrier_gain * h ** 3
                row += 1
        for i in range(N):
            A[row: row + 8, 2 * i: 2 * i + 2] = C
            b[row: row + 8] = cb
            row += 8
        H = sparse(matrix(2.0 * np.eye(2 * N)))
        f = matrix(-2.0 * np.reshape(np.asarray(dxi, float), 2 * N, order="F"))
        try:
            sol = solvers.qp(H, f, matrix(A), matrix(b), options=CVXOPT_OPTIONS)
        except Exception:  # rps: any failure commands zero velocities
            return np.zeros((2, N))
        if sol["status"] != "optimal":
            return np.zeros((2, N))
        return np.reshape(np.array(sol["x"]), (2, N), order="F")

    return barrier_certificate
