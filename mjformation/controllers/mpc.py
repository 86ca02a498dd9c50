"""Sparse linear MPC with tangent-plane obstacle half-spaces (the project's default MPC).

One QP per control step over the predicted states X_0..X_h (N 2d each) and inputs
U_0..U_{h-1} (N d each) (and, in the L1 QP, one slack sigma_ij >= 0 per agent i, step j):

    minimise  sum_{j=1..h} w_p |p_j - r_j|^2 + w_v |v_j - rv_j|^2  (j = h: see terminal_cost)
              + sum_{j=0..h-1} w_u |u_j - a_j|^2                    (a_j = 0 without feedforward)
              + rho sum sigma + sum sigma^2
    s.t.      X_0 = x(k);  X_{j+1} = A X_j + B U_j                  (dynamics, equality)
              |U_j| <= u_max;  |v_j| <= vbar_j = max(v_max, |v(k)| - j b1 u_max)  (j >= 1)
              n_{ijs}' p_{ij} + sigma_ij >= b_{ijs}                  (obstacle slot s, soft)
              n_{jm}' (p_{Ij} - p_{Jj}) + sigma_Ij + sigma_Jj >= 2 r + m_a   (pair m, soft)
              sigma >= 0

The QP is solved in error coordinates E_j = X_j - R_j, W_j = U_j - a_j (R_j = [r_j; rv_j]):
the dynamics rows become E_{j+1} - A E_j - B W_j = A R_j + B a_j - R_{j+1} (the reference's
own defect), bounds and half-spaces are shifted by the reference, and every number in the QP
is an error, not an absolute coordinate, so OSQP's relative tolerance means the same thing
anywhere in the scene and the warm start carries over between steps.
r_j, rv_j, a_j: the reference at step k + j from ``setup.preview`` (true velocities; past the
end the platform extrapolates). terminal_cost ``stage`` weighs X_h like the stages;
``lqr`` uses the per-axis DARE matrix P of (A, B, diag(w_p, w_v), w_u), so without active
constraints the first input equals the infinite-horizon LQR input for every h (tested).

**Tangent planes.** (n, b) = obstacle.halfspace(p_bar, inflate = m_o + r + backoff) at the
linearisation point p_bar_{ij}: the previous plan shifted by one step (p_bar_j = previous
p_{j+1}, the last one extrapolated with its velocity), or p + j dt v on the first step. For a
convex obstacle the half-space contains no point of the inflated obstacle, so a plan meeting it
is collision-free at the samples; ``relinearize`` re-linearises at the new plan and re-solves
that many extra times. Moving obstacles are moved by j dt v_o. Pairs: the separating plane
normal n = unit(p_bar_I - p_bar_J) (Cauchy-Schwarz makes the row conservative). The broad
phase (bounding radius, ``obstacle_range``) and fixed slots keep the pattern fixed
(:mod:`qp_barriers`).

**Soft rows (exact L1 penalty), solved hard-first.** The slack sigma_ij relaxes all of agent
i's rows at step j (its obstacle slots and its pairs) with linear weight rho, so that QP is
always feasible and, whenever the hard problem is feasible and rho exceeds the sum of the
multipliers of the rows sharing a slack, its slacks are zero and its answer is the hard one
(exact penalty). Each step first solves the hard QP (the same rows without slacks: the
rho = infinity limit of the exact penalty) and solves the L1 QP only when OSQP does not return
a trusted hard answer (infeasible or stalled). Why: the multipliers of tangent planes on the
next positions are large (the input moves p_{k+1} by only dt^2/2 u), so a rho large enough
to be exact (measured: > 1000 on the thesis scenes) dominates OSQP's cost scaling and costs
hundreds to thousands of ADMM iterations, while the hard QP has no linear cost at all. One
slack per (agent, step) instead of one per row keeps the L1 QP small (h N instead of
h (N K + M) extra variables and rows). Both QPs are set up once and updated.

What MPC guarantees, honestly: at a step whose slacks are all <= ``slack_tolerance`` (status
``solved``), the planned next position meets every half-space, so on the exact linear plant
without noise the agent is outside every inflated convex obstacle that had a slot, and
pairs are separated, at the next sample (within the QP tolerance, absorbed by the 1e-3
back-off). A step with a larger slack is reported ``relaxed`` (SolveInfo.slack = the largest
slack [units]) and carries no guarantee. Nothing is claimed between samples.

Fallback (neither QP trusted): the previous trusted plan's next input (shifted plan) if there
is one, else braking u = clip(-v / dt); both ``fallback``. OSQP runs two-phase (``coarse_eps``
1e-3 with polishing, else on to ``eps`` 1e-5, see :mod:`qp_osqp`), warm-started with the
previous hard solution shifted one step (in error coordinates E_j <- E_{j+1} exactly). SolveInfo.violation: the worst
violation of the hard rows (initial state, dynamics, input and velocity bounds) by the
returned solution, recomputed from the matrices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from mjformation.controllers.base import (
    ACCELERATION,
    FALLBACK,
    RELAXED,
    SOLVED,
    AgentModel,
    Command,
    Controller,
    ControlSetup,
    Observation,
    ParamError,
    RefSample,
    SolveInfo,
)
from mjformation.controllers.clf_cbf import QpMatrices, braking_input, check_positive
from mjformation.controllers.lqr import dlqr
from mjformation.controllers.qp_barriers import (
    ObstacleTable,
    PairPattern,
    nearest_slots,
    slot_halfspaces,
    unit_pairs,
)
from mjformation.controllers.qp_osqp import OsqpQp, csc_with_map, osqp_settings

INF = np.inf
TERMINAL_COSTS = ("stage", "lqr")


@dataclass(frozen=True)
class MpcParams:
    """Parameters of ``mpc`` (scenario section ``mpc:``).

    horizon: h >= 1 steps; position_weight, velocity_weight, input_weight: w_p, w_v, w_u;
    feedforward: penalise u - a_ref instead of u; terminal_cost: ``stage`` or ``lqr``;
    obstacles: add obstacle rows; max_obstacles_per_agent: slots per agent and step;
    obstacle_range [units]: broad-phase range from the linearisation point;
    agent_barriers: add pair rows; agent_margin [units]: m_a; pair_range [units]: pairs
    whose linearised distance minus 2 r + m_a is within this get rows;
    slack_weight: rho, the L1 weight of the per-(agent, step) slack; slack_tolerance [units]:
    slacks above it make the step ``relaxed``; relinearize: extra linearise-and-solve passes
    per step; backoff [units]: added to every inflation; all_pairs_max_agents: see clf_cbf;
    eps: OSQP eps_abs = eps_rel; max_iter: OSQP iteration cap; rho, adaptive_rho: OSQP's
    initial ADMM step and its adaptation; coarse_eps: tolerance of the first, polished ADMM
    pass (0: a single pass at eps), see :class:`qp_osqp.OsqpQp`.
    """

    horizon: int = 10
    position_weight: float = 10.0
    velocity_weight: float = 1.0
    input_weight: float = 1.0
    feedforward: bool = True
    terminal_cost: str = "stage"
    obstacles: bool = True
    max_obstacles_per_agent: int = 3
    obstacle_range: float = 5.0
    agent_barriers: bool = True
    agent_margin: float = 0.1
    pair_range: float = 5.0
    slack_weight: float = 1000.0
    slack_tolerance: float = 1e-4
    relinearize: int = 0
    backoff: float = 1e-3
    all_pairs_max_agents: int = 20
    eps: float = 1e-5
    max_iter: int = 4000
    rho: float = 0.1
    adaptive_rho: bool = True
    coarse_eps: float = 1e-3


class MpcLayout:
    """Variable and row layout of the sparse MPC QP (fixed for a run).

    Variables: X_0..X_h (state j, agent i, component c at j N n + i n + c, n = 2 d: p then v)
    | U_0..U_{h-1} | sigma (h N), sigma_{j, i} at (j N + i).
    Rows: X_0 = x | dynamics (h N n) | input box (h N d) | velocity box (h N d) |
    obstacle (h N K) | pair (h M) | sigma >= 0.
    """

    def __init__(self, model: AgentModel, params: MpcParams, table: ObstacleTable,
                 pairs: PairPattern, position_weight: float | None = None,
                 velocity_weight: float | None = None, input_weight: float | None = None,
                 state_weight_at_zero: bool = False, soft: bool = True,
                 velocity_bounds: bool = True):
        self.model, self.params, self.table, self.pairs = model, params, table, pairs
        self.soft = soft
        self.velocity_bounds = velocity_bounds
        N, d, h = model.n_agents, model.dim, params.horizon
        self.N, self.d, self.h = N, d, h
        n = 2 * d
        self.n = n
        self.K = min(params.max_obstacles_per_agent, table.count) if params.obstacles else 0
        self.M = pairs.count if params.agent_barriers else 0
        self.nx = (h + 1) * N * n
        self.nu = h * N * d
        self.n_ro = h * N * self.K  # obstacle rows (j, i, slot)
        self.n_rp = h * self.M  # pair rows (j, m)
        self.n_s = h * N if (soft and (self.K or self.M)) else 0  # slacks (j, i)
        self.nz = self.nx + self.nu + self.n_s
        (self.a00, self.a01), (self.a10, self.a11) = model.A_axis
        self.b0, self.b1 = model.B_axis[:, 0]
        self.wp = params.position_weight if position_weight is None else position_weight
        self.wv = params.velocity_weight if velocity_weight is None else velocity_weight
        self.wu = params.input_weight if input_weight is None else input_weight
        self.state_weight_at_zero = state_weight_at_zero
        self.c_pair = 2.0 * model.radius + params.agent_margin + params.backoff
        self.P_term = None
        if params.terminal_cost == "lqr":
            _, self.P_term = dlqr(model.A_axis, model.B_axis, np.diag([self.wp, self.wv]),
                                  np.array([[self.wu]]))
        self._pattern()
        self._cost()

    # ------------------------------------------------------------------ indices
    def xi(self, j: int | np.ndarray, i: int | np.ndarray, c: int | np.ndarray) -> Any:
        return (j * self.N + i) * self.n + c

    def ui(self, j: int | np.ndarray, i: int | np.ndarray, c: int | np.ndarray) -> Any:
        return self.nx + (j * self.N + i) * self.d + c

    def _pattern(self) -> None:
        N, d, h, n, K, M = self.N, self.d, self.h, self.n, self.K, self.M
        soft = self.soft
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        r = 0
        # X_0 = x
        rows.append(np.arange(N * n))
        cols.append(np.arange(N * n))
        vals.append(np.ones(N * n))
        r = N * n
        # dynamics: row for (j, i, c) at r + (j N + i) n + c
        J, I, C = np.meshgrid(np.arange(h), np.arange(N), np.arange(d), indexing="ij")
        J, I, C = J.ravel(), I.ravel(), C.ravel()
        rp = r + (J * N + I) * n + C  # position rows
        rv = rp + d  # velocity rows
        terms = [
            (rp, self.xi(J + 1, I, C), 1.0), (rp, self.xi(J, I, C), -self.a00),
            (rp, self.xi(J, I, C + d), -self.a01), (rp, self.ui(J, I, C), -self.b0),
            (rv, self.xi(J + 1, I, C + d), 1.0), (rv, self.xi(J, I, C), -self.a10),
            (rv, self.xi(J, I, C + d), -self.a11), (rv, self.ui(J, I, C), -self.b1),
        ]
        for rr, cc, v in terms:
            if v != 0.0:
                rows.append(rr)
                cols.append(cc)
                vals.append(np.full(len(rr), v))
        r += h * N * n
        self.row_dyn_end = r
        # input box
        self.row_u = r
        rows.append(r + np.arange(self.nu))
        cols.append(self.nx + np.arange(self.nu))
        vals.append(np.ones(self.nu))
        r += self.nu
        # velocity box on X_1..X_h: row (j-1, i, c)
        self.row_v = r
        rows.append(r + ((J * N + I) * d + C))
        cols.append(self.xi(J + 1, I, C + d))
        vals.append(np.ones(len(J)))
        r += h * N * d
        self.m_hard = r
        self.nnz_const = int(sum(len(v) for v in vals))
        self.const_vals = np.concatenate(vals)
        # obstacle rows (j, i, s): d entries on p_{j+1, i} and the slack sigma_{j, i}
        self.row_o = r
        s0 = self.nx + self.nu
        if K:
            Jo, Io, So = np.meshgrid(np.arange(h), np.arange(N), np.arange(K), indexing="ij")
            Jo, Io, So = Jo.ravel(), Io.ravel(), So.ravel()
            ro = r + (Jo * N + Io) * K + So
            rows.append(np.repeat(ro, d))
            cols.append((self.xi(Jo + 1, Io, 0)[:, None] + np.arange(d)).ravel())
            if soft:
                rows.append(ro)
                cols.append(s0 + Jo * N + Io)
        r += self.n_ro
        # pair rows (j, m): +n on p_I, -n on p_J, and the slacks sigma_{j, I}, sigma_{j, J}
        self.row_p = r
        if M:
            Jp, Mp = np.meshgrid(np.arange(h), np.arange(M), indexing="ij")
            Jp, Mp = Jp.ravel(), Mp.ravel()
            rpp = r + Jp * M + Mp
            ci = self.xi(Jp + 1, self.pairs.I[Mp], 0)[:, None] + np.arange(d)
            cj = self.xi(Jp + 1, self.pairs.J[Mp], 0)[:, None] + np.arange(d)
            rows.append(np.repeat(rpp, 2 * d))
            cols.append(np.concatenate([ci, cj], axis=1).ravel())
            if soft:
                rows.append(np.concatenate([rpp, rpp]))
                cols.append(np.concatenate([s0 + Jp * N + self.pairs.I[Mp],
                                            s0 + Jp * N + self.pairs.J[Mp]]))
        r += self.n_rp
        # sigma >= 0
        self.row_s = r
        rows.append(r + np.arange(self.n_s))
        cols.append(s0 + np.arange(self.n_s))
        r += self.n_s
        self.m = r
        self.A, self.perm = csc_with_map(np.concatenate(rows), np.concatenate(cols),
                                         (self.m, self.nz))
        nnz = self.A.nnz
        # COO value vector: constants | obstacle n's | obstacle slack 1 | pair coefs | pair
        # slack 1 (two per row) | sigma >= 0 ones
        self.coo = np.zeros(nnz)
        self.coo[: self.nnz_const] = self.const_vals
        c = self.nnz_const
        self.coo_o = c
        c += self.n_ro * d
        if soft:
            self.coo[c: c + self.n_ro] = 1.0
            c += self.n_ro
        self.coo_p = c
        c += self.n_rp * 2 * d
        if soft:
            self.coo[c: c + 2 * self.n_rp] = 1.0
            c += 2 * self.n_rp
        self.coo[c:] = 1.0
        assert c + self.n_s == nnz
        # bounds buffers
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.l[self.row_u: self.row_u + self.nu] = -self.model.max_input
        self.u[self.row_u: self.row_u + self.nu] = self.model.max_input
        self.u[self.row_o: self.row_s] = INF
        self.l[self.row_s:] = 0.0
        self.u[self.row_s:] = INF

    def _cost(self) -> None:
        N, d, h, n = self.N, self.d, self.h, self.n
        diag = np.zeros(self.nz)
        wp, wv = 2.0 * self.wp, 2.0 * self.wv
        xs = np.zeros((h + 1, N, n))
        xs[:, :, :d] = wp
        xs[:, :, d:] = wv
        if not self.state_weight_at_zero:
            xs[0] = 0.0
        off_r, off_c, off_v = [], [], []
        if self.P_term is not None:
            P = self.P_term
            xs[h, :, :d] = 2.0 * P[0, 0]
            xs[h, :, d:] = 2.0 * P[1, 1]
            i, c = np.meshgrid(np.arange(N), np.arange(d), indexing="ij")
            off_r.append(self.xi(h, i, c).ravel())
            off_c.append(self.xi(h, i, c + d).ravel())
            off_v.append(np.full(N * d, 2.0 * P[0, 1]))
        diag[: self.nx] = xs.ravel()
        diag[self.nx: self.nx + self.nu] = 2.0 * self.wu
        diag[self.nx + self.nu:] = 2.0  # sigma^2
        Pm = sp.diags(diag, format="csc")
        if off_r:
            Pm = Pm + sp.csc_matrix((np.concatenate(off_v), (np.concatenate(off_r),
                                                              np.concatenate(off_c))),
                                    shape=(self.nz, self.nz))
        self.P = sp.triu(Pm, format="csc")
        self.q = np.zeros(self.nz)
        self.q[self.nx + self.nu:] = self.params.slack_weight

    # ------------------------------------------------------------------ values
    def set_reference(self, r_p: np.ndarray, r_v: np.ndarray, a: np.ndarray | None
                      ) -> np.ndarray:
        """Adopt the references r_p, r_v (h+1, N, d) and input references a (h, N, d) (None:
        zero), write the dynamics-row bounds (the reference defect) and return q."""
        h, N, d = self.h, self.N, self.d
        R = np.empty((h + 1, N, 2 * d))
        R[:, :, :d] = r_p
        R[:, :, d:] = r_v
        a = np.zeros((h, N, d)) if a is None else a
        self.R, self.a = R, a
        # X = R + E, U = a + W in X_{j+1} = A X_j + B U_j:
        #   E_{j+1} - A E_j - B W_j = A R_j + B a_j - R_{j+1}
        pn = (self.a00 * R[:-1, :, :d] + self.a01 * R[:-1, :, d:] + self.b0 * a) \
            - R[1:, :, :d]
        vn = (self.a10 * R[:-1, :, :d] + self.a11 * R[:-1, :, d:] + self.b1 * a) \
            - R[1:, :, d:]
        defect = np.concatenate([pn, vn], axis=2).ravel()
        sl = slice(N * self.n, self.row_dyn_end)
        self.l[sl] = defect
        self.u[sl] = defect
        umax = self.model.max_input
        su = slice(self.row_u, self.row_u + self.nu)
        self.l[su] = -umax - a.ravel()
        self.u[su] = umax - a.ravel()
        q = self.q.copy()
        if not self.params.feedforward and np.any(a):
            q[self.nx: self.nx + self.nu] = 2.0 * self.wu * a.ravel()
        return q

    def state_bounds(self, p: np.ndarray, v: np.ndarray) -> None:
        """E_0 = [p, v] - R_0 and the velocity bounds vbar_j (into self.l / self.u); call
        after :meth:`set_reference`."""
        x = np.concatenate([p, v], axis=1)
        e0 = (x - self.R[0]).ravel()
        self.l[: self.N * self.n] = e0
        self.u[: self.N * self.n] = e0
        vmax = self.model.max_velocity if self.velocity_bounds else INF
        steps = np.arange(1, self.h + 1)[:, None, None]
        vb = np.maximum(vmax, np.abs(v)[None] - steps * self.b1 * self.model.max_input)
        rv = self.R[1:, :, self.d:]
        sl = slice(self.row_v, self.row_v + self.h * self.N * self.d)
        self.u[sl] = (vb - rv).ravel()
        self.l[sl] = (-vb - rv).ravel()

    def safety_rows(self, p_bar: np.ndarray, dt: float) -> dict[str, np.ndarray]:
        """Obstacle and pair rows linearised at p_bar (h, N, d) (positions at steps 1..h),
        written into self.coo / self.l (shifted by the reference: n' E >= b - n' r); returns
        the rows in absolute coordinates (n' p >= b) for inspection."""
        h, N, d, K, M = self.h, self.N, self.d, self.K, self.M
        out: dict[str, np.ndarray] = {}
        r_p = self.R[1:, :, :d]
        if K:
            pts = p_bar.reshape(h * N, d)
            slots = nearest_slots(pts, self.table, K, self.params.obstacle_range)
            shift = None
            if np.any(self.table.velocities):
                jj = np.repeat(np.arange(1, h + 1), N)[:, None, None]
                shift = self.table.velocities[np.maximum(slots, 0)] * (jj * dt)
            n, b = slot_halfspaces(pts, slots, self.table, shift)
            active = slots >= 0
            self.set_obstacle_rows(n.reshape(h, N, K, d), b.reshape(h, N, K),
                                   active.reshape(h, N, K))
            out.update(obstacle_normal=n.reshape(h, N, K, d), obstacle_offset=b.reshape(h, N, K),
                       obstacle_active=active.reshape(h, N, K),
                       obstacle_slot=slots.reshape(h, N, K))
        if M:
            I, J = self.pairs.I, self.pairs.J
            diff = p_bar[:, I] - p_bar[:, J]  # (h, M, d)
            n, dist = unit_pairs(diff.reshape(h * M, d))
            active = dist - self.c_pair <= self.params.pair_range
            nr = np.einsum("md,md->m", n, (r_p[:, I] - r_p[:, J]).reshape(h * M, d))
            coef = np.concatenate([n, -n], axis=1)
            self.coo[self.coo_p: self.coo_p + self.n_rp * 2 * d] = coef.ravel()
            self.l[self.row_p: self.row_p + self.n_rp] = np.where(active, self.c_pair - nr,
                                                                  -INF)
            out.update(pair_normal=n.reshape(h, M, d), pair_active=active.reshape(h, M),
                       pair_offset=np.full((h, M), self.c_pair))
        return out

    def set_obstacle_rows(self, n: np.ndarray, b: np.ndarray, active: np.ndarray) -> None:
        """Obstacle rows n' p_{j+1, i} >= b for slots (h, N, K): n (h, N, K, d), b, active
        (h, N, K); written shifted by the reference (n' E >= b - n' r)."""
        d = self.d
        nr = np.einsum("jnkd,jnd->jnk", n, self.R[1:, :, :d])
        self.coo[self.coo_o: self.coo_o + self.n_ro * d] = n.ravel()
        self.l[self.row_o: self.row_o + self.n_ro] = np.where(active, b - nr, -INF).ravel()

    def Ax(self) -> np.ndarray:
        return self.coo[self.perm]

    def matrices(self, q: np.ndarray) -> QpMatrices:
        """The QP in error coordinates (z = [E, W, sigma])."""
        A = self.A.copy()
        A.data = self.Ax()
        return QpMatrices(P=self.P, q=q, A=A, l=self.l.copy(), u=self.u.copy())

    # ------------------------------------------------------------------ solution
    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X (h+1, N, 2d), U (h, N, d), slacks (h N,)) in absolute coordinates."""
        X = z[: self.nx].reshape(self.h + 1, self.N, self.n) + self.R
        U = z[self.nx: self.nx + self.nu].reshape(self.h, self.N, self.d) + self.a
        return X, U, z[self.nx + self.nu:]

    def hard_violation(self, z: np.ndarray) -> float:
        """Worst violation of the hard rows (X_0, dynamics, input, velocity) by z."""
        self.A.data[:] = self.Ax()
        az = self.A @ z
        m = self.m_hard
        return float(max(0.0, np.max(self.l[:m] - az[:m]), np.max(az[:m] - self.u[:m])))


class ReferencePreview:
    """Reference samples at future steps, cached (setup.preview(k) is called once per k)."""

    def __init__(self, preview, velocity_scale: float = 1.0):
        self.preview = preview
        self.scale = velocity_scale
        self.cache: dict[int, RefSample] = {}

    def get(self, k: int) -> RefSample:
        s = self.cache.get(k)
        if s is None:
            s = self.preview(k)
            self.cache[k] = s
            self.cache.pop(k - 64, None)
        return s

    def window(self, k: int, h: int, now: RefSample | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r_p, r_v (h+1, N, d), a (h, N, d)) for steps k..k+h (step k from ``now``)."""
        samples = [now if now is not None else self.get(k)] + [self.get(k + j)
                                                               for j in range(1, h + 1)]
        r_p = np.stack([s.positions for s in samples])
        r_v = np.stack([s.velocities for s in samples]) * self.scale
        a = np.stack([s.accelerations for s in samples[:h]])
        return r_p, r_v, a


class MpcController(Controller):
    """Sparse tangent-plane MPC (see the module docstring)."""

    name = "mpc"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = MpcParams

    def validate_params(self) -> None:
        p = self.params
        if isinstance(p.horizon, bool) or not isinstance(p.horizon, int) or p.horizon < 1:
            raise ParamError("horizon", f"must be an integer >= 1, got {p.horizon!r}")
        if p.terminal_cost not in TERMINAL_COSTS:
            raise ParamError("terminal_cost", f"must be one of {TERMINAL_COSTS}")
        check_positive(p, "position_weight", "input_weight", "obstacle_range", "pair_range",
                       "slack_weight", "eps", "rho")
        check_positive(p, "velocity_weight", "agent_margin", "backoff", "slack_tolerance",
                       "coarse_eps", allow_zero=True)
        if p.max_obstacles_per_agent < 0:
            raise ParamError("max_obstacles_per_agent", "must be >= 0")
        if p.relinearize < 0:
            raise ParamError("relinearize", "must be >= 0")
        if p.max_iter < 1:
            raise ParamError("max_iter", "must be >= 1")

    # ------------------------------------------------------------------ set-up
    def _layouts(self, pairs: PairPattern) -> None:
        self.hard = MpcLayout(self.model, self.params, self.table, pairs, soft=False)
        self.soft = MpcLayout(self.model, self.params, self.table, pairs, soft=True)
        self.qp_hard: OsqpQp | None = None
        self.qp_soft: OsqpQp | None = None
        self.layout = self.hard
        self._z: np.ndarray | None = None  # last trusted hard solution (for the warm start)

    def reset(self, setup: ControlSetup) -> None:
        model = setup.model
        if model.dynamics not in self.dynamics:
            raise ParamError("dynamics", f"mpc drives double integrators, not {model.dynamics}")
        self.model = model
        self.dt = model.dt
        self.refs = ReferencePreview(setup.preview, self._velocity_scale(setup))
        self.table = ObstacleTable.build(setup.obstacles if self.params.obstacles else (),
                                         model.dim, model.radius, self.params.backoff)
        self._obstacles_ref: Any = setup.obstacles
        p = self.params
        self.settings = osqp_settings(eps_abs=p.eps, eps_rel=p.eps, max_iter=p.max_iter,
                                      rho=p.rho, adaptive_rho=p.adaptive_rho)
        self.plan: tuple[np.ndarray, np.ndarray] | None = None  # (X, U) of the last solve
        self.plan_step = -10
        self.last_rows: dict[str, np.ndarray] = {}
        self.last_p_bar: np.ndarray | None = None
        self.rebuilds = 0
        self.layout: MpcLayout | None = None
        self._pairs_full = not (p.agent_barriers and model.n_agents > p.all_pairs_max_agents)
        if self._pairs_full:
            self._layouts(PairPattern(model.n_agents))

    def _velocity_scale(self, setup: ControlSetup) -> float:
        return 1.0

    def _ensure_layout(self, p: np.ndarray) -> None:
        if self._pairs_full:
            return
        prm = self.params
        c = 2.0 * self.model.radius + prm.agent_margin
        reach = prm.horizon * self.dt * np.sqrt(self.model.dim) * self.model.max_velocity
        if self.layout is None or not self.layout.pairs.covers(p, prm.pair_range + reach, c):
            if self.layout is not None:
                self.rebuilds += 1
            self._layouts(PairPattern(self.model.n_agents, p, 2.0 * (prm.pair_range + reach),
                                      c))

    def linearisation_points(self, k: int, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(h, N, d) points for steps k+1..k+h: the previous plan shifted, else p + j dt v."""
        h = self.params.horizon
        if self.plan is not None and self.plan_step == k - 1:
            X = self.plan[0]
            d = self.model.dim
            pts = np.empty((h, self.model.n_agents, d))
            pts[: h - 1] = X[2:, :, :d]
            pts[h - 1] = X[h, :, :d] + self.dt * X[h, :, d:]
            return pts
        steps = np.arange(1, h + 1)[:, None, None]
        return p[None] + steps * self.dt * v[None]

    def _shifted_start(self, k: int) -> np.ndarray | None:
        """The last hard solution shifted one step (error coordinates: E_j <- E_{j+1})."""
        if self._z is None or self.plan_step != k - 1:
            return None
        lay = self.hard
        E = self._z[: lay.nx].reshape(lay.h + 1, -1)
        W = self._z[lay.nx: lay.nx + lay.nu].reshape(lay.h, -1)
        return np.concatenate([E[1:], E[-1:], W[1:], W[-1:]], axis=None)

    def _prepare(self, lay: MpcLayout, obs: Observation, p: np.ndarray, v: np.ndarray,
                 p_bar: np.ndarray) -> np.ndarray:
        r_p, r_v, a = self.refs.window(obs.step, self.params.horizon, obs.reference)
        q = lay.set_reference(r_p, r_v, a)
        lay.state_bounds(p, v)
        rows = lay.safety_rows(p_bar, self.dt)
        if lay is self.hard:
            self.last_rows = rows
            self.last_p_bar = p_bar
        return q

    def _solve(self, qp: OsqpQp | None, lay: MpcLayout, q: np.ndarray, settings: dict,
               x0: np.ndarray | None = None) -> tuple[OsqpQp, Any]:
        if qp is None:
            A = lay.A.copy()
            A.data = lay.Ax()
            ce = self.params.coarse_eps
            qp = OsqpQp(lay.P, q, A, lay.l, lay.u, settings,
                        coarse_eps=ce if ce > 0 else None)
        else:
            qp.update(q=q, l=lay.l, u=lay.u, Ax=lay.Ax())
        return qp, qp.solve(x0)

    # ------------------------------------------------------------------ step
    def __call__(self, obs: Observation) -> Command:
        p = np.asarray(obs.positions, float)
        v = np.asarray(obs.velocities, float)
        if obs.obstacles is not self._obstacles_ref and self.params.obstacles:
            self.table.refresh(obs.obstacles)
            self._obstacles_ref = obs.obstacles
        self._ensure_layout(p)
        p_bar = self.linearisation_points(obs.step, p, v)
        iters, solve_time, statuses = 0, 0.0, []
        x0 = self._shifted_start(obs.step)
        sol = None
        for _ in range(1 + self.params.relinearize):  # hard QP (the rho = inf exact penalty)
            q = self._prepare(self.hard, obs, p, v, p_bar)
            t0 = time.perf_counter()
            self.qp_hard, sol = self._solve(self.qp_hard, self.hard, q, self.settings, x0)
            solve_time += time.perf_counter() - t0
            iters += sol.iterations
            statuses.append(sol.status)
            if not sol.trusted:
                break
            x0 = None
            X, _, _ = self.hard.split(sol.x)
            p_bar = X[1:, :, : self.model.dim].copy()
        assert sol is not None
        if sol.trusted:
            self._z = sol.x
            return self._command(obs, self.hard, sol.x, iters, solve_time, statuses)
        if self.soft.n_s:  # the L1 exact-penalty QP: always feasible
            p_bar = self.last_p_bar if self.last_p_bar is not None else p_bar
            q = self._prepare(self.soft, obs, p, v, p_bar)
            t0 = time.perf_counter()
            self.qp_soft, sol = self._solve(self.qp_soft, self.soft, q, self.settings)
            solve_time += time.perf_counter() - t0
            iters += sol.iterations
            statuses.append(sol.status)
            if sol.trusted:
                self._z = None
                return self._command(obs, self.soft, sol.x, iters, solve_time, statuses)
        return self._fallback(obs, p, v, iters, solve_time, statuses)

    def _command(self, obs: Observation, lay: MpcLayout, z: np.ndarray, iters: int,
                 solve_time: float, statuses: list[str]) -> Command:
        X, U, slacks = lay.split(z)
        self.layout = lay
        self.plan = (X.copy(), U.copy())
        self.plan_step = obs.step
        slack = float(np.max(slacks, initial=0.0))
        violation = lay.hard_violation(z)
        umax = self.model.max_input
        u = np.clip(U[0], -umax, umax)
        relaxed = slack > self.params.slack_tolerance
        msg = "hard QP" if lay is self.hard else f"L1 QP after {statuses[0]}; slack {slack:.3g}"
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=RELAXED if relaxed else SOLVED, solver_status=statuses[-1],
            iterations=iters, solve_time=solve_time, slack=slack if relaxed else 0.0,
            violation=violation, message=msg))

    def _fallback(self, obs: Observation, p: np.ndarray, v: np.ndarray, iters: int,
                  solve_time: float, statuses: list[str]) -> Command:
        umax = self.model.max_input
        self._z = None
        if self.plan is not None and self.plan_step == obs.step - 1 and self.params.horizon > 1:
            X, U = self.plan
            u = np.clip(U[1], -umax, umax)
            how = "shifted previous plan"
            # the shifted plan stays the linearisation source for the next step
            self.plan = (np.concatenate([X[1:], X[-1:]]), np.concatenate([U[1:], U[-1:]]))
            self.plan_step = obs.step
        else:
            u = braking_input(self.model, p, v)
            how = "braking"
            self.plan = None
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=FALLBACK, solver_status=statuses[-1] if statuses else "", iterations=iters,
            solve_time=solve_time, fallback=True, violation=0.0,
            message=f"{how} fallback after: {', '.join(statuses)}"))


def build_mpc_qp(model: AgentModel, positions: np.ndarray, velocities: np.ndarray,
                 references: list[RefSample], obstacles=(), params: MpcParams | None = None,
                 p_bar: np.ndarray | None = None) -> tuple[QpMatrices, MpcLayout]:
    """The MPC QP of one step without solving it: references[j] is the reference at step
    k + j (j = 0..h); p_bar (h, N, d): linearisation points (default p + j dt v)."""
    params = params or MpcParams()
    h = params.horizon
    table = ObstacleTable.build(obstacles if params.obstacles else (), model.dim,
                                model.radius, params.backoff)
    lay = MpcLayout(model, params, table, PairPattern(model.n_agents))
    p = np.asarray(positions, float)
    v = np.asarray(velocities, float)
    r_p = np.stack([s.positions for s in references[: h + 1]])
    r_v = np.stack([s.velocities for s in references[: h + 1]])
    a = np.stack([s.accelerations for s in references[:h]])
    q = lay.set_reference(r_p, r_v, a)
    lay.state_bounds(p, v)
    if p_bar is None:
        steps = np.arange(1, h + 1)[:, None, None]
        p_bar = p[None] + steps * model.dt * v[None]
    lay.safety_rows(p_bar, model.dt)
    return lay.matrices(q), lay
