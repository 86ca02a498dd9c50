"""The safety filter's QP: fixed row layout, per-step values, hard-row check
(:class:`FilterLayout`; the formulation is in :mod:`mjformation.controllers.safety`).

Variables: u (N d) in stage 0 (hard); stage 1 (relaxed) appends one slack per obstacle slot,
per arena wall and per pair (sigma >= 0, in the slot's R1 and R2 rows).
Rows, in order: box (N d) | speed polygon (N S, ``speed_limit: norm``) | obstacle R1 (N K) |
[R2 (N K)] | arena R1 (N 2d) | [R2] | pair R1 (M) | [R2 (M)] | stage 1: sigma >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mjformation.controllers.barriers import (
    ObstacleTable,
    PairPattern,
    gather_slots,
    pair_normals,
    select_slots,
)
from mjformation.controllers.safety.params import SafetyFilterParams
from mjformation.core.numeric import einsum
from mjformation.core.types import AgentModel
from mjformation.qp.active_set import ActiveSetQp
from mjformation.qp.braking import one_step_stop
from mjformation.qp.matrices import QpMatrices
from mjformation.qp.osqp import csc_with_map

INF = np.inf


@dataclass
class FilterValues:
    """One step's stage-0 numbers: q (nu,) = -2 u_nom; l, u (m0,) row bounds; coo (nnz0,)
    A's values in COO order; ``Ax`` = coo[perm] (CSC order, OSQP's)."""

    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    coo: np.ndarray
    perm: np.ndarray

    @property
    def Ax(self) -> np.ndarray:
        return self.coo[self.perm]


def polygon_directions(sides: int) -> np.ndarray:
    """(S, 2) unit normals c_s = (cos 2 pi s / S, sin 2 pi s / S) of the speed polygon."""
    a = 2.0 * np.pi * np.arange(sides) / sides
    return np.stack([np.cos(a), np.sin(a)], axis=1)


class FilterLayout:
    """Fixed layout of the filter QP for one model, obstacle table and pair pattern.

    Position map (input held over the step): p_{k+1} = p + c1 v + G1 u and, for double
    integrators, p_{k+2} = p + f2v v + G2 u (needs a00 = 1, a10 = 0: with or without
    damping). Single integrator: c1 = 0, G1 = dt, no R2 (it would only be stricter).
    """

    def __init__(self, model: AgentModel, params: SafetyFilterParams, table: ObstacleTable,
                 pairs: PairPattern):
        self.model, self.params, self.table, self.pairs = model, params, table, pairs
        N, d = model.n_agents, model.dim
        self.N, self.d, self.nu = N, d, N * d
        dt = model.dt
        self.single = model.dynamics == "single_integrator"
        if self.single:
            self.c1, self.G1, self.orders = 0.0, dt, 1
            self.a11, self.b1 = 0.0, 1.0  # "next velocity" = u
            self.bound = float(min(model.max_input, model.max_velocity))
            c12, cnv = [dt], [0.0]
        else:
            (a00, a01), (a10, a11) = model.A_axis
            if a00 != 1.0 or a10 != 0.0:
                raise ValueError("the safety filter needs p+ = p + a01 v + b0 u")
            b0, b1 = model.B_axis[:, 0]
            self.c1, self.G1, self.a11, self.b1 = a01, b0, a11, b1
            self.orders = 2 if params.high_order else 1
            G2 = a00 * b0 + a01 * b1 + b0
            f2v = a00 * a01 + a01 * a11
            self.bound = float(model.max_input)
        self.gamma = gam = 1.0 - float(np.exp(-params.cbf_rate * dt))
        if not self.single:
            c12 = [b0, G2 - (1.0 - gam) * b0][: self.orders]
            cnv = [-a01, (1.0 - gam) * a01 - f2v][: self.orders]
        self.c12 = np.array(c12)  # coefficient of n'u in R1, R2
        self.cnv = np.array(cnv)  # coefficient of n'v in their lower bounds
        self.cvo = (np.array([1.0, 2.0 - (1.0 - gam)]) * dt)[: self.orders]
        self.K = min(params.max_obstacles_per_agent, table.count)
        self.M = pairs.count if params.agent_barriers else 0
        self.S = params.speed_polygon_sides if params.speed_limit == "norm" else 0
        self.A_n = 2 * d if params.arena else 0  # arena walls per agent
        if params.arena:
            lo, hi = (np.asarray(c, float) for c in params.arena)
            if lo.shape != (d,):
                raise ValueError(f"safety.arena has {lo.shape[0]} axes, the agents {d}")
            inset = model.radius + params.obstacle_margin + params.backoff
            self.arena_lo, self.arena_hi = lo + inset, hi - inset
        self.c_pair = 2.0 * model.radius + params.agent_margin + params.backoff
        vmax = model.max_velocity if not self.single else self.bound
        w = np.sqrt(d) * vmax
        vo = float(np.max(np.linalg.norm(table.velocities, axis=1), initial=0.0))
        # a barrier enters the QP while R1 is still feasible at the fastest approach
        self.range_obstacle = max(params.sensing_range, dt * (w + vo) / gam)
        self.range_pair = max(params.sensing_range, dt * 2.0 * w / gam)
        self._pattern()
        self._buffers()

    # ------------------------------------------------------------------ pattern
    def _pattern(self) -> None:
        N, d, nu, K, M, S, o, An = (self.N, self.d, self.nu, self.K, self.M, self.S,
                                    self.orders, self.A_n)
        cols_agent = np.arange(nu).reshape(N, d)
        rows, cols = [np.arange(nu)], [np.arange(nu)]  # box
        r = nu
        self.row_poly = r
        if S:
            rr = r + np.arange(N * S)
            rows.append(np.repeat(rr, 2))
            cols.append(np.repeat(cols_agent[:, :2], S, axis=0).ravel())
            r += N * S
        self.row_obs = r
        for _ in range(o):
            rows.append(np.repeat(r + np.arange(N * K), d))
            cols.append(np.repeat(cols_agent, K, axis=0).ravel())
            r += N * K
        self.row_arena = r
        for _ in range(o):  # wall (i, a, side): one entry on u_{i,a}
            rows.append(r + np.arange(N * An))
            cols.append(np.repeat(cols_agent, 2, axis=1).ravel() if An else np.zeros(0, int))
            r += N * An
        self.row_pair = r
        for _ in range(o):
            rows.append(np.repeat(r + np.arange(M), 2 * d))
            cols.append(np.concatenate([cols_agent[self.pairs.I[:M]],
                                        cols_agent[self.pairs.J[:M]]], axis=1).ravel())
            r += M
        self.m0 = r
        self.coo_r = np.concatenate(rows).astype(np.int64)
        self.coo_c = np.concatenate(cols).astype(np.int64)
        self.nnz0 = len(self.coo_r)
        self.A0, self.perm0 = csc_with_map(self.coo_r, self.coo_c, (self.m0, nu))
        # stage 1: one slack per slot / wall / pair, in its R1 (and R2) rows; sigma >= 0
        n_ob, n_ar = N * K, N * An
        self.n_sl = n_ob + n_ar + M
        er, ec = [], []
        for k in range(o):
            er += [self.row_obs + k * n_ob + np.arange(n_ob),
                   self.row_arena + k * n_ar + np.arange(n_ar),
                   self.row_pair + k * M + np.arange(M)]
            ec += [nu + np.arange(self.n_sl)]
        er.append(self.m0 + np.arange(self.n_sl))
        ec.append(nu + np.arange(self.n_sl))
        er_a, ec_a = np.concatenate(er), np.concatenate(ec)
        self.n1, self.m1 = nu + self.n_sl, self.m0 + self.n_sl
        self.A1, self.perm1 = csc_with_map(np.concatenate([self.coo_r, er_a]),
                                           np.concatenate([self.coo_c, ec_a]),
                                           (self.m1, self.n1))
        assert np.array_equal(self.A1.indices[: self.nnz0], self.A0.indices)
        self.P0 = sp.diags(np.full(nu, 2.0), format="csc")
        self.P1 = sp.diags(np.full(self.n1, 2.0), format="csc")
        self._buf1 = (np.concatenate([np.zeros(nu), np.full(self.n_sl, self.params.slack_weight)]),
                      np.zeros(self.m1), np.full(self.m1, INF),
                      np.concatenate([np.zeros(self.nnz0), np.ones(len(er_a))]))
        twins = None
        if o == 2 and self.n_sl:
            r1 = np.concatenate([self.row_obs + np.arange(n_ob),
                                 self.row_arena + np.arange(n_ar),
                                 self.row_pair + np.arange(M)])
            r2 = np.concatenate([self.row_obs + n_ob + np.arange(n_ob),
                                 self.row_arena + n_ar + np.arange(n_ar),
                                 self.row_pair + M + np.arange(M)])
            twins = (r1, r2, float(self.c12[0]), float(self.c12[1]))
        self.exact = ActiveSetQp(self.coo_r, self.coo_c, (self.m0, nu), 0,
                                 np.full(nu, 0.5), np.full(nu, 2.0), twins=twins)

    def _buffers(self) -> None:
        N, d, nu, K, M, S, o, An = (self.N, self.d, self.nu, self.K, self.M, self.S,
                                    self.orders, self.A_n)
        self._coo = np.zeros(self.nnz0)
        self._coo[:nu] = 1.0
        c = nu
        if S:
            C = polygon_directions(S)
            self._poly = C
            self._coo[c: c + N * S * 2] = np.tile(C.ravel(), N)
            c += N * S * 2
        self._coo_obs = self._coo[c: c + o * N * K * d].reshape(o, N, K, d)
        c += o * N * K * d
        sign = np.tile([1.0, -1.0], N * d)  # wall (i, a, lo) then (i, a, hi)
        for k in range(o):
            self._coo[c: c + N * An] = self.c12[k] * sign if An else 0.0
            c += N * An
        self._coo_pair = self._coo[c: c + o * M * 2 * d].reshape(o, M, 2, d)
        self._lu = np.empty((2, self.m0))
        self._lu[1, nu:] = INF
        self._lu[0, nu: self.row_obs] = -INF  # polygon rows: upper bounds only
        self._l_obs = self._lu[0, self.row_obs: self.row_arena].reshape(o, N, K)
        self._l_arena = self._lu[0, self.row_arena: self.row_pair].reshape(o, N, An)
        self._l_pair = self._lu[0, self.row_pair: self.m0].reshape(o, M)
        self._c12_4 = self.c12[:, None, None, None]
        self._c12_pair = self.c12[:, None, None, None] * np.array([1.0, -1.0])[:, None]
        self._q = np.zeros(nu)
        # pair differences by a signed incidence matrix D (M, N): D @ [p v] = [p v][I] - [p v][J]
        self._D = None
        if M:
            D = sp.csr_matrix((np.concatenate([np.ones(M), -np.ones(M)]),
                               (np.tile(np.arange(M), 2),
                                np.concatenate([self.pairs.I[:M], self.pairs.J[:M]]))),
                              shape=(M, N))
            self._D = D.toarray() if N <= 24 else D
        if self.single:  # the box and the polygon do not depend on the state
            self._lu[0, :nu] = -self.bound
            self._lu[1, :nu] = self.bound
            if S:
                self._lu[1, self.row_poly: self.row_obs] = self.bound * np.cos(np.pi / S)

    # ------------------------------------------------------------------ values
    def values(self, p: np.ndarray, v: np.ndarray, u_nom: np.ndarray) -> FilterValues:
        """Stage-0 values for positions p, velocities v, nominal input u_nom (N, d); the
        returned arrays are this layout's buffers, valid until the next call."""
        N, d, K, M, S = self.N, self.d, self.K, self.M, self.S
        gam, lu = self.gamma, self._lu
        bound = self.bound
        # --- box (and the next-step speed per component)
        box = lu[:, : self.nu]
        if not self.single:
            ub = one_step_stop(v, self.b1, bound, self.a11, 0.0, p)  # braking: always feasible
            if S and d == 2:
                box[0] = -bound
                box[1] = bound
            else:
                vf = (self.a11 * v).reshape(-1)
                vmax = self.model.max_velocity
                np.subtract(-vmax, vf, out=box[0])
                np.subtract(vmax, vf, out=box[1])
                box *= 1.0 / self.b1
                np.clip(box, -bound, bound, out=box)
                if S:  # 3-D polygon in x-y: the box keeps only |u| for x, y (z: speed too)
                    box.reshape(2, N, d)[0, :, :2] = -bound
                    box.reshape(2, N, d)[1, :, :2] = bound
        # --- speed polygon: c_s' v+ <= vmax cos(pi / S) (inscribed, so |v+| <= vmax)
        if S and not self.single:
            C = self._poly
            cap = self.model.max_velocity * np.cos(np.pi / S)
            up = lu[1, self.row_poly: self.row_obs].reshape(N, S)
            np.subtract(cap, self.a11 * (v[:, :2] @ C.T), out=up)
            up *= 1.0 / self.b1
            np.maximum(up, ub[:, :2] @ C.T, out=up)
        # --- obstacles
        if K > 0:
            H, n = self.table.halfspaces(p)
            slots = select_slots(H, K)
            if slots is not None:
                H, n = gather_slots(slots, H, n)
            nv = einsum("nkd,nd->nk", n, v)
            lo = self._l_obs
            np.multiply(self.cnv[:, None, None], nv, out=lo)
            lo -= gam * H
            if self.table.moving:
                vo = self.table.velocities if slots is None else self.table.velocities[slots]
                nvo = einsum("nkd,nkd->nk", n, np.broadcast_to(vo, n.shape))
                lo += self.cvo[:, None, None] * nvo
            np.copyto(lo, -INF, where=H > self.range_obstacle)
            np.multiply(self._c12_4, n, out=self._coo_obs)
        # --- arena walls: h = p_a - lo_a (lower), hi_a - p_a (upper), normals +-e_a
        if self.A_n:
            h = np.stack([p - self.arena_lo, self.arena_hi - p], axis=2).reshape(N, -1)
            nv = np.stack([v, -v], axis=2).reshape(N, -1)
            lo = self._l_arena
            np.multiply(self.cnv[:, None, None], nv, out=lo)
            lo -= gam * h
            np.copyto(lo, -INF, where=h > self.range_obstacle)
        # --- pairs
        if M > 0:
            if self.single:  # no velocity terms
                rd = self._D @ p
            else:
                dpv = self._D @ np.concatenate((p, v), axis=1)
                rd, vd = dpv[:, :d], dpv[:, d:]
            dist, n = pair_normals(rd)
            H = dist - self.c_pair
            lo = self._l_pair
            if self.single:
                np.multiply(H, -gam, out=lo[0])
            else:
                nv = einsum("md,md->m", n, vd)
                np.multiply(self.cnv[:, None], nv, out=lo)
                lo -= gam * H
            np.copyto(lo, -INF, where=H > self.range_pair)
            np.multiply(self._c12_pair, n[None, :, None, :], out=self._coo_pair)
        np.multiply(u_nom.reshape(-1), -2.0, out=self._q)
        return FilterValues(q=self._q, l=lu[0], u=lu[1], coo=self._coo, perm=self.perm0)

    # ------------------------------------------------------------------ checks, stages
    def product(self, vals: FilterValues, u: np.ndarray) -> np.ndarray:
        """A u (m0,) for u (nu,) from this step's COO values."""
        return np.bincount(self.coo_r, weights=vals.coo * u[self.coo_c], minlength=self.m0)

    def violation(self, vals: FilterValues, u: np.ndarray) -> float:
        """Worst violation max(l - A u, A u - u_bound, 0) of the hard (stage-0) rows."""
        az = self.product(vals, np.asarray(u, float).reshape(-1))
        return float(max(0.0, np.max(vals.l - az, initial=0.0),
                         np.max(az - vals.u, initial=0.0)))

    def stage1(self, vals: FilterValues
               ) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(P, q, l, u, Ax) of the relaxed stage for this step's stage-0 values."""
        q, l, u, Ax = self._buf1
        q[: self.nu] = vals.q
        l[: self.m0] = vals.l
        u[: self.m0] = vals.u
        Ax[: self.nnz0] = vals.Ax
        return self.P1, q, l, u, Ax[self.perm1]

    def matrices(self, vals: FilterValues) -> QpMatrices:
        """The stage-0 QP (P, q, A, l, u) of these values (copies; for tests)."""
        A = self.A0.copy()
        A.data = vals.Ax.copy()
        return QpMatrices(P=sp.triu(self.P0, format="csc"), q=vals.q.copy(), A=A,
                          l=vals.l.copy(), u=vals.u.copy())
