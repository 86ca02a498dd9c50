"""The sparse form of the default MPC's QP: the states are variables, the dynamics are
equality rows (:class:`MpcProblem`), and the COO builder both forms share.

The QP, in error coordinates E_j = X_j - R_j, W_j = U_j - a_j (R_j = [r_j; rv_j] the
reference state of step k + j, a_j its acceleration), is stated in :mod:`.` (the package
docstring); this module fixes its variable and row layout once (:meth:`MpcProblem._pattern`)
and writes the values that change each step through views of preallocated buffers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from mjformation.controllers.barriers import ObstacleTable, PairPattern
from mjformation.controllers.mpc.params import MpcParams
from mjformation.controllers.mpc.planes import Linearisation
from mjformation.core.numeric import einsum
from mjformation.core.types import AgentModel
from mjformation.qp.active_set import SOLVED as EXACT_SOLVED
from mjformation.qp.active_set_numpy import EliminatedActiveSetQp
from mjformation.qp.braking import Braking
from mjformation.qp.matrices import QpMatrices
from mjformation.qp.osqp import csc_with_map
from mjformation.qp.riccati import dlqr

INF = np.inf


def _shift_rows(src: np.ndarray, dst: np.ndarray) -> None:
    """dst[j] = src[j + 1] (rows of steps), the last step repeated."""
    dst[:-1] = src[1:]
    dst[-1] = src[-1]



class _Coo:
    """Accumulates a COO pattern block by block; each block keeps its slice of the values."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.n = 0

    def add(self, rows: np.ndarray, cols: np.ndarray, value: float | np.ndarray = 0.0
            ) -> slice:
        rows = np.asarray(rows, np.int64).ravel()
        cols = np.asarray(cols, np.int64).ravel()
        self.rows.append(rows)
        self.cols.append(cols)
        self.vals.append(np.broadcast_to(np.asarray(value, float), rows.shape).copy())
        sl = slice(self.n, self.n + len(rows))
        self.n += len(rows)
        return sl


class MpcProblem:
    """The default MPC's QP (module docstring): fixed variable/row layout and sparsity pattern,
    and the per-step value fill (a fixed number of numpy calls whatever N, h).

    Variables: E_1..E_h (state j, agent i, component c at ((j-1) N + i) n + c, n = 2 d: p then
    v) | W_0..W_{h-1} | mu (M, terminal rows only) | sigma (h N, soft only), sigma_{j, i} at
    (j-1) N + i.
    Rows: dynamics (h N n) | input box (h N d) | velocity box (h N d) | obstacle point rows
    (h N K) | terminal look-ahead rows (N K) | pair rows (steps 1..h, or 1..h-1 with the
    terminal rows) | terminal pair rows (4 M) | sigma >= 0.

    Terminal pair rows: one separating plane n' x = mu_m + s_m per pair (s_m = n'(r_I + r_J)/2
    the reference midpoint, so mu is an error too) with both ends of S_I on one side and both
    ends of S_J on the other: n' P_I - mu >= c/2 - ..., mu - n' P_J >= c/2 - ... (P in
    {p_h, p_h + tau v_h}). That is the four-vertex condition min_{S_I} n'x - max_{S_J} n'x >= c
    with linearly independent rows: the four vertex rows of S_I - S_J themselves are dependent
    (row 4 = row 2 + row 3 - row 1), so an active set holding them all is singular.

    Names: ``A_pattern`` (m, nz) is the constraint matrix's CSC pattern (its values, in COO
    order, are ``coo``; ``Ax()`` gives them in CSC order); the per-axis dynamics are
    ``model.A_axis`` / ``model.B_axis`` (entries a00 .. a11, b0, b1); ``a`` (h, N, d) is the
    reference acceleration a_j [units/s^2].
    """

    def __init__(self, model: AgentModel, params: MpcParams, table: ObstacleTable,
                 pairs: PairPattern, soft: bool):
        self.model, self.params, self.table, self.pairs = model, params, table, pairs
        self.soft = soft
        N, d, h = model.n_agents, model.dim, params.horizon
        n = 2 * d
        self.N, self.d, self.h, self.n = N, d, h, n
        self.K = min(params.max_obstacles_per_agent, table.count) if params.obstacles else 0
        self.M = pairs.count if params.agent_barriers else 0
        self.T = bool(params.terminal_braking)
        K, M, T = self.K, self.M, self.T
        self.nx, self.nu = h * N * n, h * N * d
        self.n_s = h * N if (soft and (K or M)) else 0
        self.n_m = M if T else 0  # terminal pair plane offsets mu
        self.hp = h - 1 if T else h  # steps with pair point rows
        self.nz = self.nx + self.nu + self.n_m + self.n_s
        (self.a00, self.a01), (self.a10, self.a11) = model.A_axis
        if self.a00 != 1.0 or self.a10 != 0.0:  # the value fills drop these terms
            raise ValueError("mpc needs p+ = p + a01 v + b0 u, v+ = a11 v + b1 u")
        self.b0, self.b1 = model.B_axis[:, 0]
        self.wp, self.wv, self.wu = (params.position_weight, params.velocity_weight,
                                     params.input_weight)
        self.c_pair = 2.0 * model.radius + params.agent_margin + params.backoff
        self.braking = Braking(model.A_axis, model.B_axis, model.max_input)
        self.pair_diff = None  # (M, N) signed incidence, pv[I] - pv[J] = D @ pv (few agents)
        if 0 < self.M and N <= 24:
            D = np.zeros((self.M, N))
            D[np.arange(self.M), pairs.I[: self.M]] = 1.0
            D[np.arange(self.M), pairs.J[: self.M]] = -1.0
            self.pair_diff = D
        self._vb_j = np.arange(1, h + 1)[:, None, None]
        self._vb_decay = self.a11 ** self._vb_j
        self._vb_drop = self._vb_j * self.b1 * model.max_input
        self.P_term = None
        self._exact: Any = None  # :meth:`refine`'s active-set solver, made at first use
        if params.terminal_cost == "lqr":
            _, self.P_term = dlqr(model.A_axis, model.B_axis, np.diag([self.wp, self.wv]),
                                  np.array([[self.wu]]))
        self._pattern()
        self._cost()

    # ------------------------------------------------------------------ indices
    def xi(self, j: Any, i: Any, c: Any) -> Any:
        """Column of component c of E_j (j = 1..h) of agent i."""
        return ((j - 1) * self.N + i) * self.n + c

    def ui(self, j: Any, i: Any, c: Any) -> Any:
        """Column of component c of W_j (j = 0..h-1) of agent i."""
        return self.nx + (j * self.N + i) * self.d + c

    def si(self, j: Any, i: Any) -> Any:
        """Column of sigma_{j, i} (j = 1..h)."""
        return self.nx + self.nu + self.n_m + (j - 1) * self.N + i

    def mi(self, m: Any) -> Any:
        """Column of the terminal plane offset mu_m of pair m."""
        return self.nx + self.nu + m

    def _pattern(self) -> None:
        """The sparsity pattern of the rows l <= A z <= u (values filled per step).

        z (nz,) = [E_1..E_h (h N 2d) | W_0..W_{h-1} (h N d) | mu (M, with the terminal rows)
        | sigma (h N, soft QP only)], E = X - R [units, units/s], W = U - a [units/s^2],
        mu [units], sigma [units]. With the per-axis model p+ = p + a01 v + b0 u,
        v+ = a11 v + b1 u (a00 = 1, a10 = 0), the rows, in this order, are

        * dynamics (h N 2d), row (j, i, c) for j = 0..h-1, equality:
          E_{j+1} - A E_j - B W_j = A R_j + B a_j - R_{j+1} (E_0 = x(k) - R_0 is data, so
          step 0 has no E_0 entries; entries 1 on E_{j+1}, -b0 / -b1 on W_j, -a01 / -a11 on
          E_j);
        * input box (h N d): -u_max - a_j <= W_j <= u_max - a_j;
        * velocity box (h N d), row (j, i, c): |rv_{j+1} + E_{j+1, v}| <= vbar_{j+1};
        * obstacle point rows (h N K), row (j, i, s) for j = 1..h: n' E_{j, p}
          [+ sigma_{j, i}] >= b - n' r_j (slot s of agent i; n (d,) unit normal);
        * terminal look-ahead rows (N K, with ``terminal_braking``): n' (E_{h, p} +
          tau_i E_{h, v}) [+ sigma_{h, i}] >= b - n' (r_h + tau_i rv_h) (tau_i [s]);
        * pair rows (hp M, hp = h - 1 with the terminal rows, else h), row (j, m):
          n' (E_{j, p_I} - E_{j, p_J}) [+ sigma_{j, I} + sigma_{j, J}] >= c - n' (r_I - r_J);
        * terminal pair rows (4 M), row (k, m): k = 0, 1: n' (E_{h, p_I} + a_k tau_I
          E_{h, v_I}) - mu_m >= ..; k = 2, 3: mu_m - n' (E_{h, p_J} + a_k tau_J E_{h, v_J})
          >= .. (a_k = 0, 1, 0, 1) [+ the agent's sigma_h];
        * sigma >= 0 (n_s).

        Sets the row offsets ``row_*``, the value slices ``v_*`` of the variable entries (and
        their reshaped views ``vals_*``), ``A_pattern`` with the COO -> CSC map ``perm``,
        and the per-step buffers R (h+1, N, 2d), a (h, N, d), tau (N,).
        """
        N, d, h, n, K, M, T = self.N, self.d, self.h, self.n, self.K, self.M, self.T
        soft = self.n_s > 0
        coo = _Coo()
        g = np.meshgrid(np.arange(h), np.arange(N), np.arange(d), indexing="ij")
        J, I, C = (x.ravel() for x in g)  # (j, i, c), j = 0..h-1
        # dynamics (j, i, c): E_{j+1} - A E_j - B W_j (E_0 is data)
        rp = (J * N + I) * n + C
        rv = rp + d
        coo.add(rp, self.xi(J + 1, I, C), 1.0)
        coo.add(rv, self.xi(J + 1, I, C + d), 1.0)
        coo.add(rp, self.ui(J, I, C), -self.b0)
        coo.add(rv, self.ui(J, I, C), -self.b1)
        later = J >= 1
        Jl, Il, Cl, rpl, rvl = J[later], I[later], C[later], rp[later], rv[later]
        for rr, cc, val in ((rpl, self.xi(Jl, Il, Cl), -self.a00),
                            (rpl, self.xi(Jl, Il, Cl + d), -self.a01),
                            (rvl, self.xi(Jl, Il, Cl), -self.a10),
                            (rvl, self.xi(Jl, Il, Cl + d), -self.a11)):
            if val != 0.0:
                coo.add(rr, cc, val)
        r = h * N * n
        self.row_u = r
        coo.add(r + np.arange(self.nu), self.nx + np.arange(self.nu), 1.0)
        r += self.nu
        self.row_v = r  # velocity of E_{j+1}: row (j, i, c)
        coo.add(r + (J * N + I) * d + C, self.xi(J + 1, I, C + d), 1.0)
        r += h * N * d
        self.m_hard = r
        # obstacle point rows (j, i, s), j = 1..h: n' p_j [+ sigma_{j, i}]
        self.row_o = r
        go = np.meshgrid(np.arange(1, h + 1), np.arange(N), np.arange(K), indexing="ij")
        Jo, Io, So = (x.ravel() for x in go)
        ro = r + ((Jo - 1) * N + Io) * K + So
        dd = np.arange(d)
        self.v_on = coo.add(np.repeat(ro, d), (self.xi(Jo, Io, 0)[:, None] + dd).ravel())
        if soft and K:
            coo.add(ro, self.si(Jo, Io), 1.0)
        r += h * N * K
        # terminal look-ahead rows (i, s): n' (p_h + tau_i v_h) [+ sigma_{h, i}]
        self.row_q = r
        self.n_q = N * K if T else 0
        if self.n_q:
            gq = np.meshgrid(np.arange(N), np.arange(K), indexing="ij")
            Iq, Sq = (x.ravel() for x in gq)
            rq = r + Iq * K + Sq
            cp = self.xi(h, Iq, 0)[:, None] + dd
            self.v_oq = coo.add(np.repeat(rq, 2 * d), np.concatenate([cp, cp + d], 1).ravel())
            if soft:
                coo.add(rq, self.si(h, Iq), 1.0)
        r += self.n_q
        # pair rows (j, m), j = 1..hp: n' (p_I - p_J) [+ sigma_I + sigma_J]
        self.row_p = r
        PI, PJ = self.pairs.I[:M], self.pairs.J[:M]
        hp = self.hp
        gp = np.meshgrid(np.arange(1, hp + 1), np.arange(M), indexing="ij")
        Jp, Mp = (x.ravel() for x in gp)
        rpp = r + (Jp - 1) * M + Mp
        ci = self.xi(Jp, PI[Mp], 0)[:, None] + dd
        cj = self.xi(Jp, PJ[Mp], 0)[:, None] + dd
        self.v_pn = coo.add(np.repeat(rpp, 2 * d), np.concatenate([ci, cj], 1).ravel())
        if soft and M:
            coo.add(np.concatenate([rpp, rpp]),
                    np.concatenate([self.si(Jp, PI[Mp]), self.si(Jp, PJ[Mp])]), 1.0)
        r += hp * M
        # terminal pair rows (k, m): k = 0, 1: n'(p_I + a tau_I v_I) - mu; k = 2, 3:
        # mu - n'(p_J + a tau_J v_J) (a = 0 at p, 1 at the look-ahead point)
        self.row_t = r
        self.n_t = 4 * M if T else 0
        if self.n_t:
            gt = np.meshgrid(np.arange(4), np.arange(M), indexing="ij")
            Ct, Mt = (x.ravel() for x in gt)
            rt = r + Ct * M + Mt
            agent = np.where(Ct < 2, PI[Mt], PJ[Mt])
            cp = self.xi(h, agent, 0)[:, None] + dd
            self.v_pt = coo.add(np.repeat(rt, 2 * d), np.concatenate([cp, cp + d], 1).ravel())
            coo.add(rt, self.mi(Mt), np.where(Ct < 2, -1.0, 1.0))
            if soft:
                coo.add(rt, self.si(h, agent), 1.0)
        r += self.n_t
        self._finish_pattern(coo, r)
        # views of the variable blocks of the value vector
        self.vals_on = self.coo[self.v_on].reshape(h, N, K, d) if K else None
        self.vals_oq = self.coo[self.v_oq].reshape(N, K, 2, d) if self.n_q else None
        self.vals_pn = self.coo[self.v_pn].reshape(hp, M, 2, d) if M else None
        self.vals_pt = self.coo[self.v_pt].reshape(4, M, 2, d) if self.n_t else None
        self.l_dyn = self.l[: h * N * n].reshape(h, N, n)
        self.u_dyn = self.u[: h * N * n].reshape(h, N, n)
        self.R = np.zeros((h + 1, N, n))
        self.a = np.zeros((h, N, d))
        self.tau = np.zeros(N)

    def _finish_pattern(self, coo: _Coo, r: int) -> None:
        """Shared by both QP forms once the safety rows end at row r: the slack rows
        (sigma >= 0), the CSC pattern with its COO -> CSC map, the terminal tables, and the
        bound vectors l, u (m,) with their per-block views."""
        h, N, d, K, M, hp = self.h, self.N, self.d, self.K, self.M, self.hp
        self.row_s = r
        coo.add(r + np.arange(self.n_s), self.si(1, 0) + np.arange(self.n_s), 1.0)
        self.m = r + self.n_s
        self.coo_r = np.concatenate(coo.rows)
        self.coo_c = np.concatenate(coo.cols)
        self.A_pattern, self.perm = csc_with_map(self.coo_r, self.coo_c, (self.m, self.nz))
        self.coo = np.concatenate(coo.vals)
        self._terminal_tables()
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.u[self.m_hard:] = INF
        self.l[self.row_s:] = 0.0
        self.l_ub = self.l[self.row_u: self.row_u + self.nu].reshape(h, N, d)
        self.u_ub = self.u[self.row_u: self.row_u + self.nu].reshape(h, N, d)
        self.l_vb = self.l[self.row_v: self.row_v + self.nu].reshape(h, N, d)
        self.u_vb = self.u[self.row_v: self.row_v + self.nu].reshape(h, N, d)
        self.l_o = self.l[self.row_o: self.row_q].reshape(h, N, K)
        self.l_q = self.l[self.row_q: self.row_p].reshape(N, K) if self.n_q else None
        self.l_p = self.l[self.row_p: self.row_t].reshape(hp, M)
        self.l_t = self.l[self.row_t: self.row_s].reshape(4, M) if self.n_t else None

    def _terminal_tables(self) -> None:
        """Per terminal pair row (k, m): side sign (+ for I, - for J), look-ahead switch a_k
        (0 at p_h, 1 at p_h + tau v_h) and its agent, as (4,) and (4, M) tables; and the
        slot table (h N, K) slot k = obstacle k (at most K obstacles: no gathering)."""
        self.slot_all = np.broadcast_to(np.arange(self.K), (self.h * self.N, self.K))
        self.t_sign = np.array([1.0, 1.0, -1.0, -1.0])
        self.t_look = np.array([0.0, 1.0, 0.0, 1.0])
        self.t_sign4, self.t_look4 = self.t_sign[:, None], self.t_look[:, None]
        self.t_signlook4 = self.t_sign4 * self.t_look4  # (factors 0, +-1: exact products)
        I, J = self.pairs.I[: self.M], self.pairs.J[: self.M]
        self.t_agent = np.stack([I, I, J, J])
        self.pair_ij = np.stack([I, J])  # (2, M)

    def _cost(self) -> None:
        N, d, h, n = self.N, self.d, self.h, self.n
        diag = np.zeros(self.nz)
        xs = np.zeros((h, N, n))
        xs[:, :, :d] = 2.0 * self.wp
        xs[:, :, d:] = 2.0 * self.wv
        off_r, off_c, off_v = [], [], []
        if self.P_term is not None:
            P = self.P_term
            xs[h - 1, :, :d] = 2.0 * P[0, 0]
            xs[h - 1, :, d:] = 2.0 * P[1, 1]
            i, c = np.meshgrid(np.arange(N), np.arange(d), indexing="ij")
            off_r.append(self.xi(h, i, c).ravel())
            off_c.append(self.xi(h, i, c + d).ravel())
            off_v.append(np.full(N * d, 2.0 * P[0, 1]))
        diag[: self.nx] = xs.ravel()
        diag[self.nx: self.nx + self.nu] = 2.0 * self.wu
        s0 = self.nx + self.nu + self.n_m
        diag[s0:] = 2.0  # sigma^2 (mu has no cost)
        Pm = sp.diags(diag, format="csc")
        if off_r:
            Pm = Pm + sp.csc_matrix((np.concatenate(off_v), (np.concatenate(off_r),
                                                              np.concatenate(off_c))),
                                    shape=(self.nz, self.nz))
        self.P = sp.triu(Pm, format="csc")
        self.q = np.zeros(self.nz)
        self.q[s0:] = self.params.slack_weight

    # ------------------------------------------------------------------ values
    def set_reference(self, r_p: np.ndarray, r_v: np.ndarray, a: np.ndarray | None
                      ) -> np.ndarray:
        """Adopt the references r_p, r_v (h+1, N, d), a (h, N, d) (None: zero): the dynamics
        bounds of steps j >= 1 (the reference's own defect) and the input box; returns q."""
        d = self.d
        R, a_ref = self.R, self.a
        R[:, :, :d] = r_p
        R[:, :, d:] = r_v
        if a is None:
            a_ref[:] = 0.0
        else:
            a_ref[:] = a
        #   E_{j+1} - A E_j - B W_j = A R_j + B a_j - R_{j+1}  (a00 = 1, a10 = 0)
        dyn = self.l_dyn
        dyn[1:, :, :d] = (R[1:-1, :, :d] + self.a01 * R[1:-1, :, d:] + self.b0 * a_ref[1:]
                          - R[2:, :, :d])
        dyn[1:, :, d:] = self.a11 * R[1:-1, :, d:] + self.b1 * a_ref[1:] - R[2:, :, d:]
        self.u_dyn[1:] = dyn[1:]
        umax = self.model.max_input
        np.subtract(-umax, a_ref, out=self.l_ub)
        np.subtract(umax, a_ref, out=self.u_ub)
        if not self.params.feedforward and a is not None and np.any(a):
            q = self.q.copy()
            q[self.nx: self.nx + self.nu] = 2.0 * self.wu * a_ref.ravel()
            return q
        return self.q

    def set_state(self, p: np.ndarray, v: np.ndarray, vb: np.ndarray | None = None,
                  tau: np.ndarray | None = None) -> None:
        """The rows that depend on x(k): step-0 dynamics (A x + B a_0 - R_1), the velocity
        bounds vbar_j (``vb`` (h, N, d)) and the look-ahead tau_i (N,) (both computed here
        unless given; call after :meth:`set_reference`)."""
        d, h = self.d, self.h
        R, a_ref = self.R, self.a
        dyn = self.l_dyn
        dyn[0, :, :d] = p + self.a01 * v + self.b0 * a_ref[0] - R[1, :, :d]
        dyn[0, :, d:] = self.a11 * v + self.b1 * a_ref[0] - R[1, :, d:]
        self.u_dyn[0] = dyn[0]
        vb = self.velocity_bounds(v) if vb is None else vb
        rv = R[1:, :, d:]
        np.subtract(vb, rv, out=self.u_vb)
        np.subtract(-vb, rv, out=self.l_vb)
        self.tau = self.braking.lookahead(vb[h - 1].max(axis=1)) if tau is None else tau

    def velocity_bounds(self, v: np.ndarray) -> np.ndarray:
        """vbar (h, N, d) = max(v_max, a11^j |v| - j b1 u_max), j = 1..h: never below the
        speed reachable by braking, so the bound cannot make the QP infeasible on entry."""
        if self.a11 == 1.0:
            t = np.abs(v)[None] - self._vb_drop
        else:
            t = self._vb_decay * np.abs(v)[None] - self._vb_drop
        return np.maximum(t, self.model.max_velocity, out=t)  # (t: a fresh (h, N, d))

    def set_rows(self, lin: Linearisation) -> None:
        """Write the safety rows of ``lin`` (absolute n' p >= b) in error coordinates."""
        self._lin = lin
        d, h, K, M = self.d, self.h, self.K, self.M
        rp = self.R[1:, :, :d]  # (h, N, d)
        if K:
            n, b, act = lin.obstacle_normal, lin.obstacle_offset, lin.obstacle_active
            self.vals_on[...] = n
            self.l_o[...] = np.where(act, b - einsum("jikd,jid->jik", n, rp), -INF)
            if self.n_q:
                tau = lin.tau
                nh = n[h - 1]
                self.vals_oq[:, :, 0] = nh
                self.vals_oq[:, :, 1] = tau[:, None, None] * nh
                rq = rp[h - 1] + tau[:, None] * self.R[h, :, d:]
                self.l_q[...] = np.where(act[h - 1], b[h - 1] - einsum("ikd,id->ik", nh, rq),
                                         -INF)
        if M:
            n, act = lin.pair_normal, lin.pair_active
            I, J = self.pairs.I[:M], self.pairs.J[:M]
            hp = self.hp
            self.vals_pn[:, :, 0] = n[:hp]
            self.vals_pn[:, :, 1] = -n[:hp]
            rd = rp[:hp, I] - rp[:hp, J]
            self.l_p[...] = np.where(act[:hp], self.c_pair - einsum("jmd,jmd->jm", n[:hp],
                                                                       rd), -INF)
            if self.n_t:
                self._terminal_pairs(lin, self.R[h, :, :d], self.R[h, :, d:])

    def _terminal_pairs(self, lin: Linearisation, xp: np.ndarray, xv: np.ndarray) -> None:
        """Values and bounds of the 4 M terminal pair rows, shifted by the states xp, xv
        (N, d) the rows are written around (the reference, or the zero-input plan)."""
        M, h = self.M, self.h
        I, J = self.pairs.I[:M], self.pairs.J[:M]
        nh, act = lin.pair_normal[h - 1], lin.pair_active[h - 1]
        ta = self.t_look4 * lin.tau[self.t_agent]  # (4, M): a_k tau of the row's agent
        self._write_terminal_pair_values(nh, ta)
        # l = c/2 - n'(x_I - x_J)/2 - sign a tau n'x_v(agent) (the mu shift s_m included)
        D = self.pair_diff  # (D @ xp = xp[I] - xp[J] bit for bit: entries 0, +-1)
        half = 0.5 * einsum("md,md->m", nh, D @ xp if D is not None else xp[I] - xp[J])
        nv = einsum("kmd,md->km", xv[self.t_agent], nh)
        lt = 0.5 * self.c_pair - half - self.t_sign4 * ta * nv
        np.copyto(self.l_t, np.where(act, lt, -INF))

    def _write_terminal_pair_values(self, nh: np.ndarray, ta: np.ndarray) -> None:
        """The entries of the terminal pair rows: sign_k n on p_h, sign_k a_k tau n on v_h."""
        vt = self.vals_pt
        side = self.t_sign[:, None, None] * nh  # (4, M, d)
        vt[:, :, 0] = side
        vt[:, :, 1] = ta[:, :, None] * side

    def mu_start(self, X: np.ndarray, lin: Linearisation, xp: np.ndarray) -> np.ndarray:
        """mu (M,) placing each terminal pair plane midway between the look-ahead segments
        of the plan X (h, N, 2d) (shifted by the states xp (N, d) the rows use)."""
        h, d, ij = self.h, self.d, self.pair_ij
        nh = lin.pair_normal[h - 1]
        xh = X[h - 1].reshape(self.N, 2, d)[ij]  # (2, M, 2, d): [I, J] x [p, v]
        w = einsum("smcd,md->smc", xh, nh)  # n'p, n'v of I and J
        lo_i = w[0, :, 0] + np.minimum(w[0, :, 1] * lin.tau[ij[0]], 0.0)
        hi_j = w[1, :, 0] + np.maximum(w[1, :, 1] * lin.tau[ij[1]], 0.0)
        return 0.5 * (lo_i + hi_j) - 0.5 * einsum("md,md->m", nh, xp[ij[0]] + xp[ij[1]])

    def shift_duals(self, y: np.ndarray, old: Linearisation, new: Linearisation) -> np.ndarray:
        """A dual warm start (m,) for this step from the multipliers y of the previous step's
        QP, shifted like the candidate: the row of step j + 1 goes to step j (same obstacle for
        obstacle slots), the terminal rows stay terminal rows, the last step of the
        dynamics / box rows is repeated."""
        h, N, n, d = self.h, self.N, self.n, self.d
        out = np.zeros(self.m)
        for a, b, w in ((0, h * N * n, N * n), (self.row_u, self.row_u + self.nu, N * d),
                        (self.row_v, self.row_v + self.nu, N * d)):
            _shift_rows(y[a:b].reshape(h, w), out[a:b].reshape(h, w))
        self._shift_safety_duals(y, old, new, out)
        return out

    def _shift_safety_duals(self, y: np.ndarray, old: Linearisation, new: Linearisation,
                            out: np.ndarray) -> None:
        h, N, K = self.h, self.N, self.K
        if K:
            src = y[self.row_o: self.row_q].reshape(h, N, K)
            dst = out[self.row_o: self.row_q].reshape(h, N, K)
            so, sn = old.obstacle_slot, new.obstacle_slot
            # step j <- step j + 1 (j < h), the terminal step h <- the terminal step
            from_o = np.concatenate([so[1:], so[-1:]])
            from_y = np.concatenate([src[1:], src[-1:]])
            srcq = y[self.row_q: self.row_p].reshape(N, K) if self.n_q else None
            if old.identity_slots and new.identity_slots:
                # slot k is obstacle k: a row keeps its multiplier when active in both steps
                np.copyto(dst, np.where((sn >= 0) & (from_o >= 0), from_y, 0.0))
                if srcq is not None:
                    out[self.row_q: self.row_p] = np.where(
                        (sn[-1] >= 0) & (so[-1] >= 0), srcq, 0.0).ravel()
                self._shift_pair_duals(y, out)
                return
            eq = (sn[..., :, None] == from_o[..., None, :]) & (sn[..., :, None] >= 0)
            pick = np.take_along_axis(from_y, eq.argmax(-1), -1)
            dst[...] = np.where(eq.any(-1), pick, 0.0)
            if srcq is not None:
                eqq = (sn[-1][..., :, None] == so[-1][..., None, :]) & (sn[-1][..., :, None] >= 0)
                out[self.row_q: self.row_p] = np.where(
                    eqq.any(-1), np.take_along_axis(srcq, eqq.argmax(-1), -1), 0.0).ravel()
        self._shift_pair_duals(y, out)

    def _shift_pair_duals(self, y: np.ndarray, out: np.ndarray) -> None:
        M = self.M
        if M and self.hp:
            _shift_rows(y[self.row_p: self.row_t].reshape(self.hp, M),
                        out[self.row_p: self.row_t].reshape(self.hp, M))
        out[self.row_t: self.row_s] = y[self.row_t: self.row_s]

    def Ax(self) -> np.ndarray:
        return self.coo[self.perm]

    def matrices(self, q: np.ndarray) -> QpMatrices:
        """The QP in error coordinates (z = [E, W, sigma])."""
        A = self.A_pattern.copy()
        A.data = self.Ax()
        return QpMatrices(P=self.P, q=q, A=A, l=self.l.copy(), u=self.u.copy())

    # ------------------------------------------------------------------ solution
    def split(self, z: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X (h+1, N, 2d) with X_0 = x0 (N, 2d), U (h, N, d), slacks (h N,)), absolute."""
        X = np.empty((self.h + 1, self.N, self.n))
        X[0] = x0
        X[1:] = z[: self.nx].reshape(self.h, self.N, self.n) + self.R[1:]
        U = z[self.nx: self.nx + self.nu].reshape(self.h, self.N, self.d) + self.a
        return X, U, z[self.nx + self.nu + self.n_m:]

    def encode(self, X: np.ndarray, U: np.ndarray, lin: Linearisation | None = None
               ) -> np.ndarray:
        """z (nz,) of an absolute plan X (h, N, 2d) (steps 1..h), U (h, N, d); zero slacks;
        the terminal pair offsets mu midway between the plan's segments (``lin``: the rows'
        normals; default the last :meth:`set_rows`)."""
        z = np.zeros(self.nz)
        z[: self.nx] = (X - self.R[1:]).ravel()
        z[self.nx: self.nx + self.nu] = (U - self.a).ravel()
        self._encode_mu(z, X, lin)
        return z

    def _encode_mu(self, z: np.ndarray, X: np.ndarray, lin: Linearisation | None) -> None:
        lin = lin if lin is not None else getattr(self, "_lin", None)
        if self.n_m and lin is not None and lin.pair_normal is not None:
            z[self.mi(0): self.mi(0) + self.M] = self.mu_start(X, lin, self._mu_shift())

    def _mu_shift(self) -> np.ndarray:
        return self.R[self.h, :, : self.d]

    def row_violations(self, z: np.ndarray) -> np.ndarray:
        """(m,) max(l - A z, A z - u, 0) per row, from this step's values (COO sums)."""
        az = np.bincount(self.coo_r, weights=self.coo * z[self.coo_c], minlength=self.m)
        dl = self.l - az
        np.subtract(az, self.u, out=az)
        np.maximum(dl, az, out=dl)
        return np.maximum(dl, 0.0, out=dl)

    # ------------------------------------------------------------------ exact solve
    def _offset_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, coefficients) (n_m, 4) of the plane offsets: mu_m sits in the 4 terminal
        rows of pair m, sorted by coefficient: the two I-side rows (-1), the two J-side (+1)."""
        w1, nm = self.nx + self.nu, self.n_m
        mu = np.flatnonzero((self.coo_c >= w1) & (self.coo_c < w1 + nm))
        mu = mu[np.lexsort((self.coo[mu], self.coo_c[mu]))].reshape(nm, 4)
        rows, coef = self.coo_r[mu], self.coo[mu]
        assert np.all(coef == [-1.0, -1.0, 1.0, 1.0])
        return rows, coef

    def _exact_solver(self) -> Any:
        """The hard QP's active-set solver: the numpy passes with the states eliminated per
        (agent, axis) channel through the dynamics rows
        (:mod:`~mjformation.qp.active_set_numpy`)."""
        mu_rows, mu_coef = self._offset_rows()
        return EliminatedActiveSetQp(self.coo_r, self.coo_c, (self.m, self.nz), self.P,
                                     self.model.A_axis, self.model.B_axis, self.h, self.N,
                                     self.d, mu_rows, mu_coef)

    def refine(self, x: np.ndarray | None, y: np.ndarray | None, q: np.ndarray, l: np.ndarray,
               u: np.ndarray, max_passes: int = 6,
               guess: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, bool, float] | None:
        """The exact minimiser of the hard QP with data (q (nz,), l, u (m,)) and this step's
        matrix values, as (z (nz,), y (m,) in OSQP's convention, first, violation), or None.

        A primal-dual active-set iteration (:mod:`~mjformation.qp.active_set` for the
        condensed form, compiled; :mod:`~mjformation.qp.active_set_numpy` for the sparse form,
        the same passes with the states eliminated) from the rows that ``guess`` (m,) marks
        (the controller's active-set-first solve: the previous exact answer's multipliers,
        shifted), or without it from OSQP's iterate (x, y): l-active where A x - l < -y,
        u-active where u - A x < y. first: the start was already the optimal active set;
        violation: max(l - A z, A z - u, 0) over the rows [units]. None on a (nearly)
        dependent active set (e.g. an agent wedged between two obstacles), after
        ``max_passes``, or when the full-space stationarity check fails.
        """
        if self._exact is None:
            self._exact = self._exact_solver()
        if guess is None:  # OSQP's guess from its iterate, as +-1 multipliers
            az = np.bincount(self.coo_r, weights=self.coo * x[self.coo_c], minlength=self.m)
            guess = (u - az < y).astype(float) - (az - l < -y)
        res = self._exact.solve(self.coo, q, l, u, guess, 1e6, max_passes)
        if res.status != EXACT_SOLVED:
            return None
        return res.z, res.y, res.first, res.violation
