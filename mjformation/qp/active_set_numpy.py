"""The exact active-set passes of :mod:`~mjformation.qp.active_set` in numpy, for a QP whose
first variables are the states of a linear chain (the sparse MPC's QP).

The QP (z (n,) = [E (nx,), W (nu,), mu (nm,), ...], rows A (m, nx + nu + nm + ..)):

    minimise   1/2 z' P z + q' z
    subject to l <= A z <= u,

where the first nx rows are the dynamics equalities of ``n_channels`` identical channels
(one per agent and axis): per channel, with 2h states e (p and v of steps 1..h) and h inputs
w, e_j = A e_{j-1} + B w_{j-1} + c_j (e_0 = 0; c = l = u of the dynamics rows), i.e.
M_E e + M_W w = c. So e = G w + Phi c with Phi = M_E^-1 (2h, 2h) and G = -Phi M_W (2h, h),
and over all channels E = Z W + F (Z (nx, nu) block-diagonal by channel, F = Phi c). The
reduced problem in W is min 1/2 W' H W + g' W with H = kron(H_ch, I) per channel,
H_ch = [G; I]' P_ch [G; I] (P_ch: one channel's cost; the same for every channel) and
g = [Z; I]' (P z_F + q), z_F = [F, 0, 0]. With the rows R held at their active bound,
C_W W + C_mu mu = b (C_W = C_W + C_E Z, b = l or u minus C_E F), the KKT conditions are
W = H^-1 (C_W' lam - g) and

    [[C_W H^-1 C_W', C_mu], [C_mu', 0]] [lam; mu] = [b + C_W H^-1 g; g_mu]

(mu: zero-cost plane offsets, each in exactly 4 rows with coefficients -1, -1, +1, +1; only
those an active row holds are unknowns, a free one goes midway into the interval its rows
allow). This is :func:`~mjformation.qp.active_set.active_set_kernel`'s system with W the
costed block; the passes are the same (start from the rows the multipliers y0 mark, drop the
row with the most wrong-signed multiplier, add the violated ones; give up on a dependent
active set or after ``max_passes``), and :meth:`EliminatedActiveSetQp.solve` has the
kernel's interface and result. The answer is checked in the full space: the dynamics
multipliers are recovered from the state columns (M_E' y_E = -(P z + q + A_R' y_R)_E, per
channel with Phi'), and the stationarity residual P z + q + A'y must be below 1e-7 of its
largest term. Sign convention: OSQP's, y = -lam (y <= 0 on l-active rows).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dgesv as _dgesv

from mjformation.qp.active_set import (
    DEPENDENT,
    MAX_PASSES,
    NOT_STATIONARY,
    SOLVED,
    ActiveSetResult,
)
from mjformation.qp.osqp import PatternRows

INF = np.inf
# the ufuncs' reductions called directly (ndarray.max / .min / .any add a Python wrapper)
_amax, _amin, _any = np.maximum.reduce, np.minimum.reduce, np.logical_or.reduce

#: A's rows are read off a dense copy while m n is at most this many entries
DENSE_ROWS_LIMIT = 8192


def _failed(status: int, passes: int) -> ActiveSetResult:
    return ActiveSetResult(status, np.zeros(0), np.zeros(0), INF, passes, False)


class EliminatedActiveSetQp:
    """The constant structure of the chained QP (module docstring): A's COO pattern
    (rows, cols, shape (m, n)), P (n, n) upper triangle, the per-axis model (A_axis (2, 2),
    B_axis (2, 1)), horizon h, ``n_agents`` N and ``dim`` d (N d channels; state (j, i, c)
    at ((j-1) N + i) 2d + c, input (j, i, k) at nx + (j N + i) d + k), and the offsets' rows
    and coefficients (nm, 4)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int],
                 P: sp.csc_matrix, A_axis: np.ndarray, B_axis: np.ndarray, horizon: int,
                 n_agents: int, dim: int, mu_rows: np.ndarray, mu_coef: np.ndarray):
        h, N, d = horizon, n_agents, dim
        self.h, self.N, self.d = h, N, d
        self.m, self.nz = shape
        self.nx, self.nu, self.nm = 2 * h * N * d, h * N * d, len(mu_rows)
        nx, nu, nm = self.nx, self.nu, self.nm
        self.coo_r, self.coo_c = rows, cols
        Pf = sp.coo_matrix(P + sp.triu(P, 1).T)
        self._P_coo = (Pf.row.astype(np.intp), Pf.col.astype(np.intp), Pf.data)
        Pd = Pf.tocsr()
        A = np.array(A_axis, float)
        B = np.array(B_axis, float)[:, 0]
        ME = np.eye(2 * h)
        MW = np.zeros((2 * h, h))
        for j in range(h):
            MW[2 * j: 2 * j + 2, j] = -B
            if j:
                ME[2 * j: 2 * j + 2, 2 * j - 2: 2 * j] = -A
        self._Phi = np.linalg.inv(ME)
        self._G = -self._Phi @ MW  # (2h, h)
        # channel 0: its states (p, v of steps 1..h), then its inputs
        ie = np.ravel([[(j - 1) * N * 2 * d, (j - 1) * N * 2 * d + d] for j in range(1, h + 1)])
        idx = np.concatenate([ie, nx + np.arange(h) * N * d])
        GI = np.vstack([self._G, np.eye(h)])
        self.hess_channel = GI.T @ Pd[idx][:, idx].toarray() @ GI  # H_ch (h, h)
        self._Hch_inv = np.linalg.inv(self.hess_channel)
        Z = np.zeros((h, N, 2, d, h, N, d))
        for i in range(N):
            for k in range(d):
                Z[:, i, :, k, :, i, k] = self._G.reshape(h, 2, h)
        self._Z = Z.reshape(nx, nu)
        self._mu_rows, self._mu_coef = mu_rows, mu_coef
        self._ineq = np.arange(self.m) >= nx
        self._rows = PatternRows(rows, cols, shape, DENSE_ROWS_LIMIT)
        # the rows holding the offsets lie in one block: one test says no offset is held
        self._mu_span = ((int(mu_rows.min()), int(mu_rows.max()) + 1) if nm else (0, 0))
        # h = 1: H^-1 is one number per channel (a scalar product, the same bits as matmul)
        self._hinv_scalar = float(self._Hch_inv[0, 0]) if h == 1 else None
        # read-only constants of every solve (never written: only read or re-bound)
        self._mu_first = mu_rows[:, 0].copy()
        self._no_held = np.zeros(nm, bool)
        self._no_used = np.zeros(0, np.intp)

    def _to_channels(self, e: np.ndarray) -> np.ndarray:
        """State-ordered (nx,) -> (2h, N d): row (j, p / v), column (agent i, axis k)."""
        N, d, h = self.N, self.d, self.h
        return e.reshape(h, N, 2, d).transpose(0, 2, 1, 3).reshape(2 * h, N * d)

    def _from_channels(self, c: np.ndarray) -> np.ndarray:
        """(2h, N d) channel-ordered -> state-ordered (nx,)."""
        N, d, h = self.N, self.d, self.h
        return c.reshape(h, 2, N, d).transpose(0, 2, 1, 3).reshape(-1)

    def _hinv(self, w: np.ndarray) -> np.ndarray:
        """H^-1 applied to input-ordered rows w (..., nu) (channel by channel)."""
        if self._hinv_scalar is not None:
            return self._hinv_scalar * w
        sh = w.shape
        t = w.reshape(-1, self.h, self.N * self.d)
        return np.matmul(self._Hch_inv, t).reshape(sh)

    def solve(self, values: np.ndarray, g: np.ndarray, l: np.ndarray, u: np.ndarray,
              y0: np.ndarray, cap_scale: float = 1e6, max_passes: int = 6) -> ActiveSetResult:
        """The QP with A's values (nnz,) in COO order, cost q = ``g`` (n,), bounds l, u (m,),
        from the active set the multipliers y0 (m,) mark (l-active where y0 < -1e-9
        max(1, |y0|_inf), u-active where y0 > that, only rows with a finite bound there).
        A solution whose largest entry exceeds ``cap_scale`` max(1, |g_reduced|_inf) counts
        as a dependent active set. Result: as :meth:`ActiveSetQp.solve` (violation:
        max(l - A z, A z - u, 0) over the rows, by COO sums)."""
        nx, nu, nm = self.nx, self.nu, self.nm
        w0, w1 = nx, nx + nu
        q = g
        ineq = self._ineq
        # (a row whose bound is infinite, out of range, cannot be held)
        tol = 1e-9 * max(1.0, float(_amax(np.abs(y0), initial=0.0)))
        lo = ineq & (y0 < -tol) & (l > -INF)
        hi = ineq & (y0 > tol) & (u < INF)
        zf = np.zeros(self.nz)
        pr, pc, pv = self._P_coo
        zf[:nx] = self._from_channels(self._Phi @ self._to_channels(l[:nx]))  # F
        g = np.bincount(pr, weights=pv * zf[pc], minlength=self.nz) + q
        gw = g[w0:w1] + (self._G.T @ self._to_channels(g[:nx])).ravel()
        hg = self._hinv(gw)
        big = None  # cap_scale max(1, |g|_inf), only needed when the solution exceeds it
        rows = self._rows
        rows.load(values)
        mu_rows = self._mu_rows
        mu_a, mu_b = self._mu_span
        # offsets whose rows have bounds (the pair in range: all four rows); the others stay 0
        bounded = np.isfinite(l[self._mu_first])
        free_all = bounded.nonzero()[0]  # the free offsets while no active row holds one
        any_bounded = len(free_all) > 0
        no_held = self._no_held
        used = held = self._no_used
        first = True  # the start guess is the optimal active set
        for passes in range(1, max_passes + 1):
            act = lo | hi
            R = act.nonzero()[0]
            k = len(R)
            C = rows.rows(act, R)
            side = hi[R]
            b = np.where(hi, u, l)[R]
            ce = np.flatnonzero(C[:, :nx].any(axis=0))  # the few states the rows touch
            Ce = C[:, ce]
            CW = C[:, w0:w1] + Ce @ self._Z[ce]
            b -= Ce @ zf[ce]
            if nm:  # the offsets an active row holds (mu_m sits in the 4 rows of pair m)
                if _any(act[mu_a:mu_b]):
                    held = act[mu_rows].any(axis=1)
                    used = held.nonzero()[0]
                else:
                    held, used = no_held, used[:0]
            X = self._hinv(CW)  # (k, nu): rows of (H^-1 C_W')'
            ku = len(used)
            if ku:
                K = np.zeros((k + ku, k + ku))
                K[:k, :k] = CW @ X.T
                K[:k, k:] = C[:, w1 + used]
                K[k:, :k] = K[:k, k:].T
                rhs = np.concatenate([b + CW @ hg, g[w1 + used]])
            else:
                K, rhs = CW @ X.T, b + CW @ hg
            # LAPACK's LU directly: a third of np.linalg.solve's overhead
            sol, info = _dgesv(K, rhs)[2:] if k + ku else (rhs, 0)
            smax = _amax(np.abs(sol), initial=0.0)
            if not smax <= cap_scale and big is None:
                big = cap_scale * max(1.0, float(np.abs(g).max()))
            if info != 0 or not (smax <= cap_scale or smax <= big):
                # a (nearly) dependent active set (e.g. an agent wedged between obstacles:
                # more active rows than inputs)
                return _failed(DEPENDENT, passes)
            lam = sol[:k]
            z = zf.copy()
            W = lam @ X
            W -= hg
            z[w0:w1] = W
            z[:nx] += self._from_channels(self._G @ W.reshape(self.h, -1))
            if ku:
                z[w1 + used] = sol[k:]  # a free mu stays 0 here
            az = rows.product(z)
            if any_bounded:
                free = free_all if held is no_held else np.flatnonzero(bounded & ~held)
                if len(free):
                    self._place_free_mu(z, az, l, free)
            slam = np.where(side, -lam, lam)  # >= 0 at the optimum (u-active rows: lam <= 0)
            smin = _amin(slam) if k else 0.0
            wrong = k and smin < 0.0 and smin < -1e-9 * max(1.0, float(np.abs(lam).max()))
            dl = l - az
            du = az - u
            viol = np.maximum(dl, du) > 1e-9
            viol &= ineq ^ act  # the inequality rows not held (act lies within ineq)
            violated = _any(viol)
            if not (wrong or violated):
                y = self._duals(z, q, R, lam)
                if y is None:
                    return _failed(NOT_STATIONARY, passes)
                return ActiveSetResult(SOLVED, z, y, self._violation(z, l, u), passes, first)
            first = False
            if wrong:
                worst = R[np.argmin(slam)]
                lo[worst] = hi[worst] = False
            if violated:
                lo |= viol & (dl > 1e-9)
                hi |= viol & (du > 1e-9)
        return _failed(MAX_PASSES, max_passes)

    def _violation(self, z: np.ndarray, l: np.ndarray, u: np.ndarray) -> float:
        """max(l - A z, A z - u, 0) over the rows, A z by COO sums."""
        az = np.bincount(self.coo_r, weights=self._rows.values * z[self.coo_c],
                         minlength=self.m)
        dl = l - az
        np.subtract(az, u, out=az)
        np.maximum(dl, az, out=dl)
        return float(_amax(np.maximum(dl, 0.0, out=dl), initial=0.0))

    def _place_free_mu(self, z: np.ndarray, az: np.ndarray, l: np.ndarray, free: np.ndarray
                       ) -> None:
        """The plane offsets mu ``free`` (held by no active row, zero in z; az = A z; their
        pairs in range, so all four rows bounded) go midway into the interval their rows
        allow: -mu >= l - row(mu = 0) for the I side, mu >= l - row(mu = 0) for J; az
        follows."""
        rows = self._mu_rows[free]  # (F, 4)
        bound = l[rows] - az[rows]
        mid = 0.5 * (np.maximum(bound[:, 2], bound[:, 3]) - np.maximum(bound[:, 0], bound[:, 1]))
        z[self.nx + self.nu + free] = mid
        az[rows] += self._mu_coef[free] * mid[:, None]

    def _duals(self, z: np.ndarray, q: np.ndarray, R: np.ndarray, lam: np.ndarray
               ) -> np.ndarray | None:
        """y (m,): -lam on the active rows R, the dynamics multipliers from the state columns,
        or None unless the stationarity residual is below 1e-7 of its largest term."""
        nx = self.nx
        vals = self._rows.values
        y = np.zeros(self.m)
        y[R] = -lam
        pr, pc, pv = self._P_coo
        grad = np.bincount(pr, weights=pv * z[pc], minlength=self.nz) + q
        aty = np.bincount(self.coo_c, weights=vals * y[self.coo_r], minlength=self.nz)
        r = self._to_channels(grad[:nx] + aty[:nx])
        y[:nx] = -self._from_channels(self._Phi.T @ r)
        aty = np.bincount(self.coo_c, weights=vals * y[self.coo_r], minlength=self.nz)
        scale = max(1.0, float(np.abs(grad).max()), float(np.abs(aty).max()))
        if np.abs(grad + aty).max() > 1e-7 * scale:
            return None
        return y
