"""A thin OSQP (1.x) wrapper for receding-horizon QPs: set up once, update values, trust by status.

The problem is the OSQP standard form

    minimise 1/2 z' P z + q' z   subject to   l <= A z <= u,

set up once per run with a fixed sparsity pattern; each control step only ``update`` s the
values that changed (q, l, u, and A's non-zeros in CSC order) and re-solves warm-started from
the previous iterate (OSQP's own warm start; after an untrusted solve the last *trusted*
primal/dual pair is restored first, so a failed step does not poison the next one). OSQP
silently keeps its old data when it rejects an update (crossed bounds, wrong sizes); that is
checked here and the next solve is then reported untrusted instead of solving stale data.

Trust rule (``QpSolution.trusted``): status ``solved`` is trusted after a finite check;
``solved inaccurate`` is trusted only if the independent violation max(l - A z, A z - u, 0)
recomputed here from the matrices is <= ``accept_violation``; every other status (infeasible,
max iterations, time limit, non-convex, unsolved) is not trusted. ``infeasible`` flags a
primal-infeasibility certificate, which drives the controllers' relaxation ladders.

Two-phase solve (``coarse_eps``, used by the MPC): QPs whose active rows have tiny authority
(a tangent plane on the next position, which the input moves by only dt^2/2 u) have huge
multipliers, and ADMM needs thousands of iterations to reach 1e-5 on them. Phase 1 runs ADMM
to ``coarse_eps`` with OSQP's polishing (an exact KKT solve on the guessed active set); its
answer is kept when polishing succeeded and the violation recomputed here is <=
``polish_violation``; otherwise phase 2 continues from that iterate to the tight tolerance
with the ordinary trust rule. One dummy variable with an active equality row is appended
internally in this mode (invisible to callers): OSQP prints a line to stdout whenever it
polishes a problem without active rows, and the dummy row keeps the active set non-empty.

Settings (``osqp_settings``): eps_abs = eps_rel = 1e-5 (the controllers add a 1e-3 back-off to
their safety rows, far above the resulting residual), polishing off unless two-phase,
adaptive rho on, termination checked every 5 iterations (warm-started control QPs converge in
a few tens), verbose off.

Speed: the pybind extension object (``OSQP._solver``) is called directly for update/solve when
present, skipping the Python wrapper's per-call bookkeeping (about 12 us per step, half of a
small QP's whole solve); the public API is the fallback and gives identical results.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from mjformation.errors import SolverError

OSQP_INF = 1e30  # OSQP_INFTY: bounds beyond this are "no bound"

_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_INACCURATE = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
_PRIMAL_INFEASIBLE = (int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE),
                      int(osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE))

DEFAULT_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "eps_prim_inf": 1e-6,
    "max_iter": 4000,
    "polishing": False,
    "adaptive_rho": True,
    "check_termination": 5,
    "warm_starting": True,
    "verbose": False,
}


def osqp_settings(**overrides: Any) -> dict[str, Any]:
    """The default OSQP settings (see the module docstring) with ``overrides``."""
    out = dict(DEFAULT_SETTINGS)
    out.update(overrides)
    return out


def row_violation(A: sp.spmatrix, z: np.ndarray, l: np.ndarray, u: np.ndarray) -> float:
    """Worst violation max_i max(l_i - (A z)_i, (A z)_i - u_i, 0) [row units] (inf-norm)."""
    if A.shape[0] == 0:
        return 0.0
    az = A @ z
    return float(max(0.0, np.max(l - az), np.max(az - u)))


@dataclass(frozen=True)
class QpSolution:
    """x (n,), y (m,) primal/dual (copies); status: OSQP's word; status_val: its code;
    iterations (both phases); solve_time [s] (wall time of the solve calls); trusted (see
    the module docstring); violation: max row violation of x recomputed from the matrices
    when the trust rule needs it (inf for a non-finite x, NaN otherwise: callers check the
    input they return with :func:`row_violation`); infeasible: OSQP returned a primal
    infeasibility certificate (or the bounds crossed)."""

    x: np.ndarray
    y: np.ndarray
    status: str
    status_val: int
    iterations: int
    solve_time: float
    trusted: bool
    violation: float
    infeasible: bool


class OsqpQp:
    """One OSQP problem with a fixed sparsity pattern.

    Args:
        P: (n, n) sparse cost Hessian (upper triangle used); q: (n,); A: (m, n) sparse,
        kept in CSC with sorted indices (``Ax`` updates follow ``self.A.data`` order);
        l, u: (m,) bounds (+-inf allowed); settings: OSQP settings (default
        :func:`osqp_settings`); accept_violation: how far a ``solved inaccurate`` answer may
        violate the rows and still be trusted [row units]; coarse_eps: if given, the
        two-phase solve of the module docstring with that first tolerance; polish_violation:
        the largest recomputed violation of a kept polished answer.
    """

    def __init__(self, P: sp.spmatrix, q: np.ndarray, A: sp.spmatrix, l: np.ndarray,
                 u: np.ndarray, settings: dict[str, Any] | None = None,
                 accept_violation: float = 1e-4, coarse_eps: float | None = None,
                 polish_violation: float = 1e-6):
        self.P = sp.triu(sp.csc_matrix(P), format="csc")
        self.P.sort_indices()
        self.A = sp.csc_matrix(A, copy=True)
        self.A.sort_indices()
        self.n, self.m = self.A.shape[1], self.A.shape[0]
        self.q = np.array(q, float)
        self.l = np.maximum(np.array(l, float), -OSQP_INF)
        self.u = np.minimum(np.array(u, float), OSQP_INF)
        self.accept_violation = float(accept_violation)
        self.settings = osqp_settings() if settings is None else dict(settings)
        self.coarse_eps = coarse_eps
        self.polish_violation = float(polish_violation)
        self._pad = coarse_eps is not None
        k = 1 if self._pad else 0
        # internal buffers (with the dummy variable / row when padded)
        self._q = np.zeros(self.n + k)
        self._l = np.zeros(self.m + k)
        self._u = np.zeros(self.m + k)
        self._Ax = np.ones(self.A.nnz + k)
        self._q[: self.n] = self.q
        self._l[: self.m] = self.l
        self._u[: self.m] = self.u
        self._Ax[: self.A.nnz] = self.A.data
        if self._pad:
            self._q[-1] = 1.0  # min zeta s.t. zeta = 0: multiplier -1, always active
            P_int = _append_unit(self.P)
            A_int = _append_unit(self.A)
        else:
            P_int, A_int = self.P, self.A
        setup_settings = dict(self.settings)
        if self._pad:
            setup_settings.update(eps_abs=coarse_eps, eps_rel=coarse_eps, polishing=True)
        self._tight = not self._pad
        self._solver = osqp.OSQP()
        try:
            self._solver.setup(P_int, self._q, A_int, self._l, self._u, **setup_settings)
        except Exception as exc:  # OSQPException / ValueError from bad data
            raise SolverError(f"OSQP setup failed ({type(exc).__name__}: {exc})") from exc
        ext = getattr(self._solver, "_solver", None)
        self._ext = ext if ext is not None and hasattr(ext, "update_data_vec") else None
        self._good: tuple[np.ndarray, np.ndarray] | None = None
        self._restore = False
        self._rejected = ""

    # ------------------------------------------------------------------ data
    def update(self, q: np.ndarray | None = None, l: np.ndarray | None = None,
               u: np.ndarray | None = None, Ax: np.ndarray | None = None) -> None:
        """New values: q (n,), l, u (m,), Ax (nnz(A),) in ``self.A.data`` order (see the
        module docstring on rejected updates)."""
        self._rejected = ""
        n, m = self.n, self.m
        if q is not None:
            self.q = np.array(q, float)
            self._q[:n] = self.q
        if l is not None:
            self.l = np.maximum(l, -OSQP_INF)
            self._l[:m] = self.l
        if u is not None:
            self.u = np.minimum(u, OSQP_INF)
            self._u[:m] = self.u
        if Ax is not None:
            if len(Ax) != self.A.nnz:
                raise SolverError(f"Ax has {len(Ax)} values for a pattern of {self.A.nnz}")
            self.A.data[:] = Ax
            self._Ax[: self.A.nnz] = Ax
        if (l is not None or u is not None) and np.any(self.l > self.u):
            self._rejected = "crossed bounds (l > u)"
            return
        vec = q is not None or l is not None or u is not None
        if self._ext is not None:
            code = 0
            if vec:
                code = self._ext.update_data_vec(q=None if q is None else self._q,
                                                 l=None if l is None else self._l,
                                                 u=None if u is None else self._u)
            if Ax is not None and not code:
                code = self._ext.update_data_mat(P_x=None, P_i=None, A_x=self._Ax, A_i=None)
            if code:
                self._rejected = f"OSQP rejected the update (error {code})"
        else:
            kw: dict[str, Any] = {}
            if q is not None:
                kw["q"] = self._q
            if l is not None:
                kw["l"] = self._l
            if u is not None:
                kw["u"] = self._u
            if Ax is not None:
                kw["Ax"] = self._Ax
            self._solver.update(**kw)

    def _warm(self, x: np.ndarray, y: np.ndarray | None = None) -> None:
        if self._pad:
            x = np.concatenate([x, [0.0]])
            if y is not None:
                y = np.concatenate([y, [-1.0]])
        self._solver.warm_start(x=x, y=y)

    def warm_start(self, x: np.ndarray, y: np.ndarray | None = None) -> None:
        self._warm(x, y)

    # ------------------------------------------------------------------ solve
    def solve(self, x0: np.ndarray | None = None) -> QpSolution:
        """Solve from the current values; see the module docstring for ``trusted``.

        x0: an optional primal warm start (e.g. the previous plan shifted by one step); the
        dual warm start stays OSQP's (or the last trusted one after a failure).
        """
        if self._rejected:
            return QpSolution(x=np.full(self.n, np.nan), y=np.full(self.m, np.nan),
                              status=self._rejected, status_val=-1, iterations=0,
                              solve_time=0.0, trusted=False, violation=float("inf"),
                              infeasible=self._rejected.startswith("crossed"))
        if self._restore and self._good is not None:
            self._warm(self._good[0] if x0 is None else x0, self._good[1])
        elif x0 is not None:
            self._warm(x0)
        t0 = time.perf_counter()
        iters = 0
        if self._pad:
            # phase 1: coarse ADMM + polish (an exact KKT solve on the guessed active set)
            if self._tight:
                self._solver.update_settings(eps_abs=self.coarse_eps, eps_rel=self.coarse_eps)
                self._tight = False
            info, x, y = self._run()
            iters += int(info.iter)
            if int(info.status_val) == _SOLVED and int(info.status_polish) == 1 and \
                    np.all(np.isfinite(x)):
                violation = row_violation(self.A, x, self.l, self.u)
                if violation <= self.polish_violation:
                    return self._result(info, x, y, iters, t0, True, violation)
            # phase 2: continue from this iterate to the tight tolerance
            self._solver.update_settings(eps_abs=self.settings["eps_abs"],
                                         eps_rel=self.settings["eps_rel"])
            self._tight = True
        info, x, y = self._run()
        iters += int(info.iter)
        code = int(info.status_val)
        finite = bool(np.all(np.isfinite(x)))
        violation = float("nan")
        if not finite:
            violation = float("inf")
        elif code == _INACCURATE:  # only then is the check part of the trust rule
            violation = row_violation(self.A, x, self.l, self.u)
        trusted = finite and (code == _SOLVED
                              or (code == _INACCURATE and violation <= self.accept_violation))
        return self._result(info, x, y, iters, t0, trusted, violation)

    def _run(self) -> tuple[Any, np.ndarray, np.ndarray]:
        if self._ext is not None:
            self._ext.solve()
            info = self._ext.info
            x, y = self._ext.solution.x, self._ext.solution.y
        else:
            res = self._solver.solve(raise_error=False)
            info, x, y = res.info, res.x, res.y
        return info, np.array(x[: self.n]), np.array(y[: self.m])

    def _result(self, info: Any, x: np.ndarray, y: np.ndarray, iters: int, t0: float,
                trusted: bool, violation: float) -> QpSolution:
        elapsed = time.perf_counter() - t0
        code = int(info.status_val)
        if trusted:
            self._good = (x, y)
        self._restore = not trusted
        return QpSolution(x=x, y=y, status=str(info.status), status_val=code,
                          iterations=iters, solve_time=elapsed, trusted=trusted,
                          violation=violation, infeasible=code in _PRIMAL_INFEASIBLE)


def _append_unit(M: sp.csc_matrix) -> sp.csc_matrix:
    """[[M, 0], [0, 1]] in CSC, keeping M's stored entries (explicit zeros too) first."""
    r, c = M.shape
    return sp.csc_matrix((np.concatenate([M.data, [1.0]]),
                          np.concatenate([M.indices, [r]]).astype(np.int32),
                          np.concatenate([M.indptr, [M.nnz + 1]]).astype(np.int32)),
                         shape=(r + 1, c + 1))


def csc_with_map(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
                 ) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC pattern from COO (rows, cols) without duplicates, and ``perm`` with
    ``A.data = values[perm]`` for values listed in COO order.

    Build the values of a step in the (vectorised) COO order, then ``values[perm]`` is the
    ``Ax`` of :meth:`OsqpQp.update`; the pattern never changes.
    """
    rows = np.asarray(rows, np.int64)
    cols = np.asarray(cols, np.int64)
    order = np.lexsort((rows, cols))  # CSC: by column, then row
    r, c = rows[order], cols[order]
    if len(r) > 1 and np.any((np.diff(c) == 0) & (np.diff(r) == 0)):
        raise ValueError("duplicate entries in a QP pattern")
    indptr = np.zeros(shape[1] + 1, np.int64)
    np.add.at(indptr, c + 1, 1)
    indptr = np.cumsum(indptr)
    A = sp.csc_matrix((np.ones(len(r)), r.astype(np.int32), indptr.astype(np.int32)),
                      shape=shape)
    return A, order
