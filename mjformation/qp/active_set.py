"""Exact primal-dual active-set solve of a small convex QP from a guessed active set (numba).

The QP (z (n,), rows A (m, n) in CSR):

    minimise   1/2 W' H W + g' z,      W = z[w0 : w0 + nw] (the costed block, H > 0)
    subject to l <= A z <= u,

where the other entries of z are either zero-cost plane offsets mu (MPC's terminal pair
rows: mu_j sits in exactly 4 rows, coefficients -1, -1, +1, +1) or absent. With the rows R
held at their active bound (b = l on l-active rows, u on u-active ones), C z = b, the KKT
conditions are W = H^-1 (C_W' lam - g_W) and

    [[C_W H^-1 C_W', C_mu], [C_mu', 0]] [lam; mu] = [b + C_W H^-1 g_W; g_mu]

(mu only where an active row holds it; a free offset goes midway into the interval its four
rows allow). lam >= 0 on l-active rows and <= 0 on u-active ones, with every other row within
its bounds, make z the minimiser (y = -lam in OSQP's sign convention). Each pass drops the
row with the most wrong-signed multiplier and adds the violated rows; of two parallel twin
rows (the same normal on the same inputs: CLF-CBF's R1 and R2 of one slot) only the binding
one, since holding both makes the KKT matrix singular. The answer is accepted only with the
stationarity residual H W + g_W - C_W' lam (and g_mu - C_mu' lam) below 1e-7 of its largest
term; the caller's trust rule then reads the returned violation.

Compiled because a pass is a few dozen small-array operations, which in numpy cost far more
in call overhead than in arithmetic (timings in docs/controllers-qp.md). The numpy twin,
:class:`~mjformation.qp.active_set_numpy.EliminatedActiveSetQp`, runs the same passes on a QP
whose states are eliminated per channel (the sparse MPC), with the same ``solve`` interface
and :class:`ActiveSetResult`. A's COO entries may repeat (they sum).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

INF = np.inf

#: status codes of :func:`active_set_kernel`
SOLVED, MAX_PASSES, DEPENDENT, NOT_STATIONARY = 0, 1, 2, 3


class ActiveSetResult(NamedTuple):
    """status (one of the codes above), z (n,), y (m,) (OSQP's convention), worst row
    violation max(l - A z, A z - u, 0), passes run, first (the guess was optimal)."""

    status: int
    z: np.ndarray
    y: np.ndarray
    violation: float
    passes: int
    first: bool


@njit(cache=True)
def _lu_solve(K: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, bool]:
    """x with K x = rhs by LAPACK's dgesv (numba's np.linalg.solve: the LU with partial
    pivoting of scipy's LAPACK, the same bits as ``scipy.linalg.lapack.dgesv``); False on an
    exactly singular K (dgesv's info > 0)."""
    if K.shape[0] == 0:
        return rhs, True
    try:
        return np.linalg.solve(K, rhs), True
    except Exception:  # (numba raises LinAlgError for info > 0)
        return rhs, False


@njit(cache=True)
def _apply_hinv(hinv_diag, hinv, x, out):
    """out = H^-1 x for x (nw,): diagonal (hinv_diag (nw,)) or dense (hinv (nw, nw))."""
    nw = out.shape[0]
    if hinv_diag.shape[0]:
        for j in range(nw):
            out[j] = hinv_diag[j] * x[j]
    else:
        for i in range(nw):
            s = 0.0
            for j in range(nw):
                s += hinv[i, j] * x[j]
            out[i] = s


@njit(cache=True)
def active_set_kernel(indptr, indices, data, m, n, w0, nw, hinv_diag, hinv, hess, g, l, u,
                      y0, cand, mu_rows, mu_coef, mu_col0, twin_r1, twin_r2, twin_c1,
                      twin_c2, cap_scale, max_passes):
    """See the module docstring. A (m, n) CSR (indptr (m+1,), indices, data); W =
    z[w0:w0+nw]; H^-1 as ``hinv_diag`` (nw,) or, when that is empty, ``hinv`` (nw, nw); H
    for the stationarity check as ``hess`` (1, nw) (its diagonal) or (nw, nw) alike; g (n,);
    y0 (m,) the guess as multipliers (OSQP's sign convention): l-active where y0 < -tol,
    u-active where y0 > tol (tol = 1e-9 max(1, |y0|_inf)), on rows that may be active (cand
    (m,)) and whose bound is finite; mu_rows / mu_coef (nm, 4) the offsets' rows and
    coefficients, mu_col0 the column of mu_0; twins: rows r1[t], r2[t] parallel, c1[t],
    c2[t] their coefficients along the common normal; a solve with a multiplier above
    cap_scale max(1, |g|_inf) counts as a dependent active set. Returns (status, z, y,
    violation, passes, first)."""
    nm = mu_rows.shape[0]
    nt = twin_r1.shape[0]
    tol, gmax = 1.0, 1.0
    for r in range(m):
        tol = max(tol, abs(y0[r]))
    tol *= 1e-9
    for i in range(n):
        gmax = max(gmax, abs(g[i]))
    lam_cap = cap_scale * gmax
    lo = np.zeros(m, np.bool_)
    hi = np.zeros(m, np.bool_)
    for r in range(m):
        if cand[r]:
            lo[r] = y0[r] < -tol and l[r] > -INF
            hi[r] = y0[r] > tol and u[r] < INF
    diag = hinv_diag.shape[0] > 0
    z = np.zeros(n)
    y = np.zeros(m)
    az = np.zeros(m)
    hg = np.empty(nw)
    _apply_hinv(hinv_diag, hinv, g[w0:w0 + nw], hg)
    held = np.zeros(nm, np.bool_)
    bounded = np.zeros(nm, np.bool_)
    for j in range(nm):
        bounded[j] = l[mu_rows[j, 0]] > -INF
    mu_of_row = np.full(m, -1, np.int64)
    for j in range(nm):
        for t in range(4):
            mu_of_row[mu_rows[j, t]] = j
    col = np.empty(nw)
    act = np.zeros(m, np.bool_)
    first = True
    for it in range(max_passes):
        # active rows R, their bounds b and sides; the offsets they hold
        k = 0
        for r in range(m):
            act[r] = lo[r] or hi[r]
            if act[r]:
                k += 1
        R = np.empty(k, np.int64)
        k = 0
        for r in range(m):
            if act[r]:
                R[k] = r
                k += 1
        held[:] = False
        for a in range(k):
            j = mu_of_row[R[a]]
            if j >= 0:
                held[j] = True
        used = np.flatnonzero(held)
        ku = used.shape[0]
        # CW (k, nw) dense; X = rows of H^-1 CW'
        CW = np.zeros((k, nw))
        for a in range(k):
            r = R[a]
            for e in range(indptr[r], indptr[r + 1]):
                c = indices[e] - w0
                if 0 <= c < nw:
                    CW[a, c] += data[e]  # (duplicate COO entries sum, as in A z)
        X = np.empty((k, nw))
        for a in range(k):
            _apply_hinv(hinv_diag, hinv, CW[a], col)
            X[a] = col
        kk = k + ku
        K = np.zeros((kk, kk))
        rhs = np.empty(kk)
        for a in range(k):
            r = R[a]
            s = 0.0
            for j in range(nw):
                s += CW[a, j] * hg[j]
            rhs[a] = (u[r] if hi[r] else l[r]) + s
            for b in range(a, k):
                s = 0.0
                for j in range(nw):
                    s += CW[a, j] * X[b, j]
                K[a, b] = s
                K[b, a] = s
        for q in range(ku):
            j = used[q]
            rhs[k + q] = g[mu_col0 + j]
            for t in range(4):
                r = mu_rows[j, t]
                for a in range(k):
                    if R[a] == r:
                        K[a, k + q] = mu_coef[j, t]
                        K[k + q, a] = mu_coef[j, t]
        sol, ok = _lu_solve(K, rhs)
        finite, smax = True, 0.0
        for a in range(kk):
            v = abs(sol[a])
            if not v < INF:  # (inf or NaN)
                finite = False
            elif v > smax:
                smax = v
        if not ok or not finite or smax > lam_cap:
            return DEPENDENT, z, y, INF, it + 1, False
        # z: W = lam X - H^-1 g_W, held offsets from the solve, free ones midway
        z[:] = 0.0
        for j in range(nw):
            s = -hg[j]
            for a in range(k):
                s += sol[a] * X[a, j]
            z[w0 + j] = s
        for q in range(ku):
            z[mu_col0 + used[q]] = sol[k + q]
        for r in range(m):
            s = 0.0
            for e in range(indptr[r], indptr[r + 1]):
                s += data[e] * z[indices[e]]
            az[r] = s
        for j in range(nm):
            if bounded[j] and not held[j]:
                rw = mu_rows[j]
                b0 = l[rw[0]] - az[rw[0]]
                b1 = l[rw[1]] - az[rw[1]]
                b2 = l[rw[2]] - az[rw[2]]
                b3 = l[rw[3]] - az[rw[3]]
                mid = 0.5 * (max(b2, b3) - max(b0, b1))
                z[mu_col0 + j] = mid
                for t in range(4):
                    az[rw[t]] += mu_coef[j, t] * mid
        # signs of the multipliers, violated rows
        lam_abs = 0.0
        smin, worst = 0.0, -1
        for a in range(k):
            lam_abs = max(lam_abs, abs(sol[a]))
            sl = -sol[a] if hi[R[a]] else sol[a]
            if worst < 0 or sl < smin:
                smin, worst = sl, R[a]
        wrong = k > 0 and smin < -1e-9 * max(1.0, lam_abs)
        violated = False
        violation = 0.0
        viol = np.zeros(m, np.bool_)
        dl = np.empty(m)
        for r in range(m):
            dl[r] = l[r] - az[r]
            du = az[r] - u[r]
            if dl[r] != dl[r] or du != du:  # a NaN row value or bound (max() drops a NaN)
                return NOT_STATIONARY, z, y, INF, it + 1, False
            w = max(dl[r], du)
            violation = max(violation, w)
            if w > 1e-9 and cand[r] and not act[r]:
                viol[r] = True
                violated = True
        if not (wrong or violated):
            # the KKT point: y = -lam on R; stationarity P z + g + A_R' y_R = 0 in the full
            # space (P = H on W, 0 elsewhere) to 1e-7 of its largest term
            grad = g.copy()
            for i in range(nw):
                if diag:
                    grad[w0 + i] += hess[0, i] * z[w0 + i]
                else:
                    s = 0.0
                    for j in range(nw):
                        s += hess[i, j] * z[w0 + j]
                    grad[w0 + i] += s
            aty = np.zeros(n)
            for a in range(k):
                r = R[a]
                y[r] = -sol[a]
                for e in range(indptr[r], indptr[r + 1]):
                    aty[indices[e]] += data[e] * y[r]
            scale, rmax = 1.0, 0.0
            for i in range(n):
                d = abs(grad[i] + aty[i])
                if not d < INF:  # NaN or inf (max() drops a NaN; inf <= 1e-7 inf)
                    return NOT_STATIONARY, z, y, violation, it + 1, False
                scale = max(scale, abs(grad[i]), abs(aty[i]))
                rmax = max(rmax, d)
            if not rmax <= 1e-7 * scale:
                return NOT_STATIONARY, z, y, violation, it + 1, False
            return SOLVED, z, y, max(violation, 0.0), it + 1, first
        first = False
        if wrong:
            lo[worst] = False
            hi[worst] = False
        if violated:
            # of two parallel twins only the binding one: the smaller violation per unit
            # coefficient (about 0 for a held row) is left out (a held loser is released)
            lose = np.full(nt, -1, np.int64)
            for t in range(nt):
                a, b = twin_r1[t], twin_r2[t]
                va, vb = viol[a], viol[b]
                if (va or vb) and (va or act[a]) and (vb or act[b]):
                    lose[t] = b if dl[a] / twin_c1[t] >= dl[b] / twin_c2[t] else a
            for t in range(nt):
                if lose[t] >= 0:
                    viol[lose[t]] = False
                    lo[lose[t]] = False
            for r in range(m):
                if viol[r]:
                    if dl[r] > 1e-9:
                        lo[r] = True
                    if az[r] - u[r] > 1e-9:
                        hi[r] = True
    return MAX_PASSES, z, y, INF, max_passes, False


class ActiveSetQp:
    """The constant structure of one QP for :func:`active_set_kernel`: A's pattern (COO rows,
    cols of shape (m, n), values given per call in COO order), the costed block W =
    z[w0 : w0 + nw] with H^-1 and H (``diagonal``: (nw,) vectors, else (nw, nw) matrices),
    the rows that may be active, the offsets' rows (nm, 4) / coefficients and the parallel
    twins (r1, r2, c1, c2)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], w0: int,
                 hinv: np.ndarray, hess: np.ndarray, candidates: np.ndarray | None = None,
                 mu_rows: np.ndarray | None = None, mu_coef: np.ndarray | None = None,
                 mu_col0: int = 0, twins: tuple | None = None):
        r, c = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
        self.m, self.n = shape
        self.order = np.argsort(r, kind="stable")  # CSR = COO sorted by row
        self.indices = c[self.order]
        self.indptr = np.zeros(self.m + 1, np.int64)
        np.cumsum(np.bincount(r, minlength=self.m), out=self.indptr[1:])
        hinv, hess = np.asarray(hinv, float), np.asarray(hess, float)
        self.w0, self.nw = int(w0), int(hinv.shape[0])
        if hinv.ndim == 1:
            self.hinv_diag, self.hinv, self.hess = hinv, np.zeros((0, 0)), hess.reshape(1, -1)
        else:
            self.hinv_diag, self.hinv, self.hess = np.zeros(0), hinv, hess
        self.cand = (np.ones(self.m, bool) if candidates is None
                     else np.asarray(candidates, bool))
        self.mu_rows = (np.zeros((0, 4), np.int64) if mu_rows is None
                        else np.asarray(mu_rows, np.int64))
        self.mu_coef = np.zeros((0, 4)) if mu_coef is None else np.asarray(mu_coef, float)
        self.mu_col0 = int(mu_col0)
        if twins is None:
            self.twins = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        else:
            r1, r2, c1, c2 = twins
            nt = len(r1)
            self.twins = (np.asarray(r1, np.int64), np.asarray(r2, np.int64),
                          np.broadcast_to(np.asarray(c1, float), (nt,)).copy(),
                          np.broadcast_to(np.asarray(c2, float), (nt,)).copy())

    def solve(self, values: np.ndarray, g: np.ndarray, l: np.ndarray, u: np.ndarray,
              y0: np.ndarray, cap_scale: float = INF, max_passes: int = 6) -> ActiveSetResult:
        """The QP with A's values (nnz,) in COO order, cost g (n,), bounds l, u (m,), from the
        active set that the multipliers y0 (m,) mark (OSQP's sign convention; e.g. the
        previous step's answer)."""
        r1, r2, c1, c2 = self.twins
        f = np.ascontiguousarray  # one compiled signature: contiguous float64 arrays
        out = active_set_kernel(self.indptr, self.indices, values[self.order], self.m, self.n,
                                self.w0, self.nw, self.hinv_diag, self.hinv, self.hess,
                                f(g, float), f(l, float), f(u, float), f(y0, float), self.cand,
                                self.mu_rows, self.mu_coef, self.mu_col0, r1, r2, c1, c2,
                                float(cap_scale), int(max_passes))
        return ActiveSetResult(*out)
