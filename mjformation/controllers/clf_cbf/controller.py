"""CLF-CBF quadratic program with discrete-time high-order barriers (the project's default).

One QP per control step over all agents' accelerations u (N d,) and a CLF slack s:

    minimise   |u - u_nom|^2 + p_s s^2          (objective "nominal"; "min_norm": |u|^2)
    subject to CLF row, input/velocity box, obstacle CBF rows, agent-agent CBF rows.

Model (per axis, exact ZOH): p+ = a00 p + a01 v + b0 u, v+ = a10 p + a11 v + b1 u.

**Nominal input and CLF.** Tracking error e = x - r per agent, x = [p; v], r the slot. With the
reference propagated by its own acceleration a_ref (r+ = A r + B a_ref) the error obeys
e+ = A e + B (u - a_ref). V(e) = sum_i e_i' P e_i with P the per-axis DARE solution for
Q = diag(q_p, q_v), R = r_u (LQR gain K); u_nom = a_ref - K e. The decrease condition
V(e+) <= (1 - alpha) V(e) + s is quadratic in u; it is made a linear row by the first-order
Taylor expansion of V(e+(u)) at u = u_nom:

    V(e+) ~ V_nom + g' (u - u_nom),  V_nom = V((A - B K) e),  g = 2 B' P (A - B K) e,
    row:   (g' u - s) / nu <= ((1 - alpha) V(e) - V_nom + g' u_nom) / nu,  nu = max(V(e), 1).

It is exact at u_nom and, V being convex in u, a lower bound elsewhere (the error is
(u - u_nom)' B'PB (u - u_nom), small because the cost keeps u near u_nom). alpha =
``clf_decay`` * alpha_lqr with alpha_lqr = lambda_min(P^-1 (Q + K'RK)) the decrease LQR itself
guarantees, so u_nom satisfies the row and the slack is only used when barriers push u away.

**Barriers.** h(p) = sd(p) - m_o - r - backoff (obstacle) or |p_i - p_j| - 2 r - m_a - backoff
(pair); linearised with the gradient n at the current positions (tangent half-space for
obstacles, separating plane for pairs, see :mod:`qp_barriers`), which under-estimates h for
convex obstacles and for |p_i - p_j| (convex), so the linear rows imply the nonlinear ones.
Discrete exponential CBF on the predicted positions (gamma = 1 - exp(-cbf_rate dt)):

    R1:  h(p_{k+1}) >= (1 - gamma) h(p_k)
    R2:  h(p_{k+2}) >= (1 - gamma) h(p_{k+1})   (high order: the next step, u_{k+1} = u_k)

p_{k+1} = F1 + G1 u, p_{k+2} = F2 + G2 u with G1 = b0, G2 = a00 b0 + a01 b1 + b0 (input held),
so R1 is n' G1 u >= (1 - gamma) h0 - h1_free and R2 is n' (G2 - (1 - gamma) G1) u >=
(1 - gamma) h1_free - h2_free (h*_free: the rows at u = 0; a moving obstacle is moved by
j dt v_o). R1 is the safety condition: R1 at every step gives h(p_k) >= (1-gamma)^k h(p_0) >= 0
at the samples, on the exact model, for convex obstacles. R2 looks one step further, so the
agent starts braking while R1 can still be met with bounded input (G2 ~ 3 G1: R2 has three
times R1's authority); without it R1 becomes infeasible when an agent arrives fast.
Obstacles: every agent keeps its ``max_obstacles_per_agent`` nearest obstacles (by barrier
value) within range in fixed row slots; pairs within range get rows (a fixed
:class:`PairPattern`). Rows of empty slots or distant pairs have infinite bounds, so the
pattern never changes and OSQP is set up once. The range is ``sensing_range``, but at least
dt w_max / gamma (w_max = sqrt(d) v_max plus the obstacle's speed, twice sqrt(d) v_max for a
pair): R1 must already hold when a barrier enters the QP at the fastest possible approach
(dt w - gamma h <= 0 there), else it arrives infeasible.

**Box.** |u| <= u_max and |v+| <= v_max give u in [lo, hi] per component, both clipped into
[-u_max, u_max] (an agent above the velocity bound brakes at full input instead of making the
QP infeasible).

**Relaxation ladder** (each a QP set up once; the next is solved only when the previous one is
primal infeasible or untrusted):
  0. all rows hard;                                                  status ``solved``
  1. one slack sigma_p >= 0 per pair in its R1/R2 rows, cost rho_p sigma + sigma^2;  ``relaxed``
  2. slacks on obstacle slots too, cost rho_o sigma + sigma^2, rho_o > rho_p;       ``relaxed``
  3. braking fallback u = clip(-(a10 p + a11 v) / b1) (= -v/dt), ``fallback``.
rho_p = 100 and rho_o = 1000 are moderate on purpose: OSQP scales the cost by its largest
|q|, and a 1e5 linear weight turns the QP into an LP for ADMM (thousands of iterations).
A later stage whose input meets every stage-0 row anyway (stage 0 stopped at its iteration
cap, the slacks stayed at the solver residual) is reported ``solved``.
SolveInfo: slack = largest safety slack (0 when hard; the CLF slack is in ``message``),
violation = worst violation of the stage-0 (hard) rows by the returned [u, s] computed from
the matrices (the wrapper's trust check for stage 0, COO sums otherwise), not taken from the
solver. OSQP runs two-phase (``coarse_eps`` = 1e-3 then polish, else continue to ``eps`` =
1e-5), capped at ``max_iter`` with the interior-point backup for stalls (see :mod:`qp_osqp`).

Speed: the stage-0 values take a fixed number (~45) of numpy calls whatever N is: the
per-axis CLF algebra on the stacked (2, N d) error with one (6, 2) matrix product, every
obstacle of a kind queried at once (:class:`~mjformation.geometry.queries.ObstacleSet`), the
K nearest kept by barrier value (no gathering when there are at most K = 8 obstacles), pair
differences by a signed incidence matrix for up to 24 agents, all written through views of
preallocated buffers. Stage 0 is first solved exactly from the previous step's active set
(``active_set``, :meth:`ClfCbfLayout.active_set_solve`: the KKT system of the few active rows
with the diagonal P, a pass or two, trusted when primal and dual feasible with the recomputed
violation <= 1e-6, OSQP's rule for a polished answer); OSQP (then warm-started from that
answer) runs only when the guess does not settle, and after a miss the guess waits 1, 2, 4,
.. 16 steps. A pass never holds both rows R1 and R2 of one slot or pair: they are parallel
(the same normal on the same inputs), so holding both made the KKT matrix singular and the
guess fail; of two such rows the one binding along the normal is kept (the other is then met,
which the next pass checks like any row). The passes are one compiled call
(:mod:`~mjformation.qp.active_set`, numba). Measured (wave_many): the guess answers 199 of
the 200 steps (was 151: 18 misses, all two parallel rows added together, and 31 steps waiting
after them; 130 in one pass, 66 in two), step 0.112 -> 0.095 ms (earlier 0.145 -> 0.12 with the
guess itself); the answers equal OSQP's polished ones (tested to 1e-7), the closed loop to
3e-5 in position (the steps OSQP's ADMM answered before), 1e-15 at the end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from mjformation.controllers.barriers import ObstacleTable, PairPattern, gather_slots, select_slots
from mjformation.controllers.base import Controller
from mjformation.core.numeric import einsum
from mjformation.core.types import (
    ACCELERATION,
    FALLBACK,
    RELAXED,
    SOLVED,
    AgentModel,
    Command,
    ControlSetup,
    Observation,
    RefSample,
    SolveInfo,
)
from mjformation.core.validation import ParamError, check_integer, check_positive
from mjformation.qp.active_set import SOLVED as SOLVED_EXACT
from mjformation.qp.active_set import ActiveSetQp
from mjformation.qp.osqp import BACKUP_AVAILABLE, OsqpQp, QpSolution, csc_with_map, osqp_settings
from mjformation.qp.riccati import dlqr

INF = np.inf
OBJECTIVES = ("nominal", "min_norm")


@dataclass(frozen=True)
class ClfCbfParams:
    """Parameters of ``clf_cbf`` (scenario section ``clf_cbf:``).

    objective: ``nominal`` (min |u - u_nom|^2) or ``min_norm`` (min |u|^2; the CLF row then
    does all the tracking, as in the thesis); q_position, q_velocity, r_input: LQR weights
    defining u_nom and V (Q = diag(q_p, q_v) per axis, R = r_u); clf_decay: fraction (0, 1] of
    the LQR's guaranteed decrease rate demanded by the CLF row; clf_slack_weight: p_s;
    cbf_rate [1/s]: barrier decay, gamma = 1 - exp(-cbf_rate dt); high_order: add R2;
    sensing_range [units]: obstacles / pairs whose (lower-bound) barrier value is within this
    get rows; agent_barriers: add agent-agent rows; agent_margin [units]: m_a;
    max_obstacles_per_agent: obstacle slots per agent; pair_slack_weight,
    obstacle_slack_weight: rho_p, rho_o of the relaxation ladder; backoff [units]: added to
    every barrier (absorbs the QP tolerance); all_pairs_max_agents: up to this many agents
    every pair owns rows (pattern fixed for the run), above it the pattern holds the pairs
    within 2 sensing_range and is rebuilt when a pair it lacks comes within range;
    eps: OSQP eps_abs = eps_rel; max_iter: OSQP iteration cap per phase with the interior-point
    backup (``backup_solver`` and Clarabel installed), max_iter_alone: without it;
    adaptive_rho_tolerance: OSQP's (2: see docs/controllers-qp.md); static_scaling: equilibrate
    once instead of at every matrix update (:class:`qp_osqp.OsqpQp`); coarse_eps: tolerance of the
    first, polished ADMM pass (0: a single pass at eps), see :class:`qp_osqp.OsqpQp`;
    active_set: solve stage 0 first exactly from the previous step's active set
    (:meth:`ClfCbfLayout.active_set_solve`), OSQP only when that does not settle.
    """

    objective: str = "nominal"
    q_position: float = 10.0
    q_velocity: float = 1.0
    r_input: float = 1.0
    clf_decay: float = 0.5
    clf_slack_weight: float = 100.0
    cbf_rate: float = 2.0
    high_order: bool = True
    sensing_range: float = 5.0
    agent_barriers: bool = True
    agent_margin: float = 0.1
    max_obstacles_per_agent: int = 8
    pair_slack_weight: float = 100.0
    obstacle_slack_weight: float = 1e3
    backoff: float = 1e-3
    all_pairs_max_agents: int = 20
    eps: float = 1e-5
    max_iter: int = 1000
    max_iter_alone: int = 4000
    coarse_eps: float = 1e-3
    adaptive_rho_tolerance: float = 2.0
    backup_solver: bool = True
    static_scaling: bool = False
    active_set: bool = True


@dataclass(frozen=True)
class QpMatrices:
    """A QP in OSQP form: min 1/2 z'Pz + q'z s.t. l <= A z <= u (P upper triangle)."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray


@dataclass
class StepValues:
    """The numbers of one step's stage-0 QP: coo, the A values in COO order (for the
    violation check and the active-set solve); ``Ax`` = coo[perm], CSC order (OSQP's), made
    on use (the steps the active-set guess answers never need it)."""

    q: np.ndarray
    l: np.ndarray
    u: np.ndarray
    u_nom: np.ndarray  # (N, d)
    clf_scale: float
    coo: np.ndarray
    perm: np.ndarray

    @property
    def Ax(self) -> np.ndarray:
        return self.coo[self.perm]


class ClfCbfLayout:
    """Fixed variable/row layout of the CLF-CBF QP and its three ladder stages.

    Variables: u (N d) | s | sigma_pair (M, stages >= 1) | sigma_obs (N K, stage 2).
    Rows: CLF | box (N d) | obstacle R1 (N K) | [R2 (N K)] | pair R1 (M) | [R2 (M)] |
    sigma >= 0 rows of the stage. The u and s columns hold the same entries, in the same CSC
    order, in every stage (slack columns and rows come last), so one value vector serves all.
    """

    def __init__(self, model: AgentModel, params: ClfCbfParams, table: ObstacleTable,
                 pairs: PairPattern):
        self.model, self.params, self.table, self.pairs = model, params, table, pairs
        N, d = model.n_agents, model.dim
        self.N, self.d = N, d
        self.nu = N * d
        self.K = min(params.max_obstacles_per_agent, table.count)
        self.M = pairs.count if params.agent_barriers else 0
        self.orders = 2 if params.high_order else 1
        (a00, a01), (a10, a11) = model.A_axis
        if a00 != 1.0 or a10 != 0.0:
            raise ValueError("clf_cbf needs p+ = p + a01 v + b0 u (a double integrator)")
        b0, b1 = model.B_axis[:, 0]
        self.a00, self.a01, self.a10, self.a11, self.b0, self.b1 = a00, a01, a10, a11, b0, b1
        dt = model.dt
        self.gamma = 1.0 - float(np.exp(-params.cbf_rate * dt))
        self.G1 = b0
        self.G2 = a00 * b0 + a01 * b1 + b0
        self.f2p = a00 * a00 + a01 * a10  # p_{k+2} = f2p p + f2v v + G2 u (input held)
        self.f2v = a00 * a01 + a01 * a11
        # rows of [p, v] -> [p_k, p_{k+1}, p_{k+2}] at zero input
        self.free_map = np.array([[1.0, 0.0], [a00, a01], [self.f2p, self.f2v]])
        self.moving = bool(np.any(table.velocities))
        self.c_pair = 2.0 * model.radius + params.agent_margin + params.backoff
        # A barrier must act from the distance at which the input bound can still stop the
        # fastest approach (R1 feasible on entry: dt w - gamma h <= 0): h >= dt w_max / gamma,
        # w_max = sqrt(d) v_max for an obstacle (plus its own speed), twice that for a pair.
        w_obs = np.sqrt(model.dim) * model.max_velocity + float(
            np.max(np.linalg.norm(table.velocities, axis=1), initial=0.0))
        self.range_obstacle = max(params.sensing_range, dt * w_obs / self.gamma)
        self.range_pair = max(params.sensing_range,
                              dt * 2.0 * np.sqrt(model.dim) * model.max_velocity / self.gamma)
        # LQR on one axis: V, K and the decrease rate it guarantees.
        Q = np.diag([params.q_position, params.q_velocity])
        R = np.array([[params.r_input]])
        K, P = dlqr(model.A_axis, model.B_axis, Q, R)
        self.K_axis, self.P_axis = K[0], P
        self.M_cl = model.A_axis - model.B_axis @ K  # closed-loop error map per axis
        self.two_Bt = 2.0 * model.B_axis[:, 0]
        L = np.linalg.cholesky(P)
        Li = np.linalg.inv(L)
        alpha_lqr = float(np.linalg.eigvalsh(Li @ (Q + K.T @ R @ K) @ Li.T).min())
        self.alpha_lqr = alpha_lqr
        self.alpha = params.clf_decay * alpha_lqr
        self._build_pattern()
        self._stage_data()
        self._value_buffers()

    # ------------------------------------------------------------------ pattern
    def _build_pattern(self) -> None:
        N, d, nu, K, M, o = self.N, self.d, self.nu, self.K, self.M, self.orders
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        # CLF row: all u columns and s
        rows += [np.zeros(nu + 1, np.int64)]
        cols += [np.arange(nu + 1)]
        # box rows
        rows += [1 + np.arange(nu)]
        cols += [np.arange(nu)]
        r = 1 + nu
        self.row_obs = r
        agent_cols = np.arange(nu).reshape(N, d)
        for _ in range(o):  # obstacle rows: slot (i, k) acts on u_i
            rr = r + np.arange(N * K)
            rows += [np.repeat(rr, d)]
            cols += [np.repeat(agent_cols, K, axis=0).ravel()]
            r += N * K
        self.row_pair = r
        for _ in range(o):  # pair rows: u_I then u_J
            rr = r + np.arange(M)
            rows += [np.repeat(rr, 2 * d)]
            cols += [np.concatenate([agent_cols[self.pairs.I[:M]],
                                     agent_cols[self.pairs.J[:M]]], axis=1).ravel()]
            r += M
        self.m0 = r
        self.n0 = nu + 1
        coo_r = np.concatenate(rows)
        coo_c = np.concatenate(cols)
        self.coo_r, self.coo_c = coo_r, coo_c
        self.A0, self.perm0 = csc_with_map(coo_r, coo_c, (self.m0, self.n0))
        self.nnz0 = len(coo_r)
        # stage 1 / 2: slack columns in their rows, plus sigma >= 0 rows
        self.stage_A: list[sp.csc_matrix] = [self.A0]
        self.stage_n = [self.n0]
        self.stage_m = [self.m0]
        self.stage_tail: list[np.ndarray] = [np.zeros(0)]
        for stage in (1, 2):
            er, ec = [], []
            col = self.n0
            pr = np.arange(M)
            for k in range(o):  # pair slack sigma_p in R1 and R2 of pair p
                er.append(self.row_pair + k * M + pr)
                ec.append(col + pr)
            n_sl = M
            if stage == 2:
                ob = np.arange(N * K)
                for k in range(o):
                    er.append(self.row_obs + k * N * K + ob)
                    ec.append(col + M + ob)
                n_sl += N * K
            er.append(self.m0 + np.arange(n_sl))  # sigma >= 0
            ec.append(col + np.arange(n_sl))
            er_a, ec_a = np.concatenate(er), np.concatenate(ec)
            n, m = self.n0 + n_sl, self.m0 + n_sl
            A, perm = csc_with_map(np.concatenate([coo_r, er_a]),
                                   np.concatenate([coo_c, ec_a]), (m, n))
            # The u/s entries come first in CSC order and keep stage 0's order.
            assert np.array_equal(A.indices[: self.nnz0], self.A0.indices)
            self.stage_A.append(A)
            self.stage_n.append(n)
            self.stage_m.append(m)
            self.stage_tail.append(np.ones(len(er_a)))

    # ------------------------------------------------------------------ stages
    def _stage_data(self) -> None:
        """Per-stage constant parts: P, and buffers for q, l, u, Ax whose tails are fixed."""
        p = self.params
        self.stage_P: list[sp.csc_matrix] = []
        self.stage_buf: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        for stage in (0, 1, 2):
            n, m = self.stage_n[stage], self.stage_m[stage]
            n_sl = n - self.n0
            diag = np.concatenate([np.full(self.nu, 2.0), [2.0 * p.clf_slack_weight],
                                   np.full(n_sl, 2.0)])
            self.stage_P.append(sp.diags(diag, format="csc"))
            q = np.zeros(n)
            q[self.n0: self.n0 + self.M] = p.pair_slack_weight
            q[self.n0 + self.M:] = p.obstacle_slack_weight
            l = np.zeros(m)
            u = np.full(m, INF)
            Ax = np.zeros(self.stage_A[stage].nnz)
            Ax[self.nnz0:] = self.stage_tail[stage]
            self.stage_buf.append((q, l, u, Ax))

    def stage_data(self, stage: int, vals: StepValues
                   ) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(P, q, l, u, Ax) of ``stage`` for this step's stage-0 values."""
        if stage == 0:
            return self.stage_P[0], vals.q, vals.l, vals.u, vals.Ax
        q, l, u, Ax = self.stage_buf[stage]
        q[: self.n0] = vals.q
        l[: self.m0] = vals.l
        u[: self.m0] = vals.u
        Ax[: self.nnz0] = vals.Ax
        return self.stage_P[stage], q, l, u, Ax

    # ------------------------------------------------------------------ values
    def _value_buffers(self) -> None:
        """Per-step buffers with their constant parts written once (box coefficients, the
        infinite upper bounds of the barrier rows, the CLF row's -1 on s and l = -inf)."""
        N, d, K, M, nu, o = self.N, self.d, self.K, self.M, self.nu, self.orders
        self._coo = np.zeros(self.nnz0)
        self._coo[nu] = -1.0
        self._coo[nu + 1: 2 * nu + 1] = 1.0
        self._lu = np.empty((2, self.m0))
        self._lu[0, 0] = -INF
        self._lu[1, 1 + nu:] = INF
        self._E = np.empty((2, nu))
        self._q = np.zeros(self.n0)
        c = 2 * nu + 1
        self._coo_obs = self._coo[c: c + o * N * K * d].reshape(o, N, K, d)
        c += o * N * K * d
        self._coo_pair = self._coo[c: c + o * M * 2 * d].reshape(o, M, 2, d)
        r = 1 + nu
        self._l_obs = self._lu[0, r: r + o * N * K].reshape(o, N, K)
        r += o * N * K
        self._l_pair = self._lu[0, r: r + o * M].reshape(o, M)
        self._box = self._lu[:, 1: nu + 1]
        gam1 = 1.0 - self.gamma
        # rows at u = 0: R1 = (1-g) h0 - h1_free, R2 = (1-g) h1_free - h2_free with
        # h_s_free = h0 + n'(Q_s - p), Q_1 - p = a01 v, Q_2 - p = f2v v (a00 = 1, a10 = 0)
        self._c12 = np.array([self.G1, self.G2 - gam1 * self.G1])[:o]
        self._cnv = np.array([-self.a01, gam1 * self.a01 - self.f2v])[:o]
        self._cvo = np.array([1.0, 2.0 - gam1])[:o] * self.model.dt
        self._cnv3, self._cnv2 = self._cnv[:, None, None], self._cnv[:, None]
        self._c12_4 = self._c12[:, None, None, None]
        self._c12_pair = self._c12[:, None, None, None] * np.array([1.0, -1.0])[:, None]
        self._pair_diff = None  # (M, N) signed incidence: one small matmul for few agents
        if 0 < M and N <= 24:
            D = np.zeros((M, N))
            D[np.arange(M), self.pairs.I[:M]] = 1.0
            D[np.arange(M), self.pairs.J[:M]] = -1.0
            self._pair_diff = D
        # CLF algebra on the stacked error E (2, nu): [P; M'PM; 2B'PM; K] @ E in one call
        Mcl, P = self.M_cl, self.P_axis
        self._clf_map = np.vstack([P, Mcl.T @ P @ Mcl, self.two_Bt @ P @ Mcl, self.K_axis])
        self._pm_vmax = np.array([-self.model.max_velocity, self.model.max_velocity])[:, None]
        # stage 0's exact active-set solve (P diagonal). R1 and R2 of one obstacle slot / pair
        # are parallel rows (the same normal on the same inputs, coefficients G1 and
        # G2 - (1 - gamma) G1): never held together
        twins = None
        if o == 2 and N * K + M:
            nk = N * K
            r1 = np.concatenate([self.row_obs + np.arange(nk), self.row_pair + np.arange(M)])
            r2 = np.concatenate([self.row_obs + nk + np.arange(nk),
                                 self.row_pair + M + np.arange(M)])
            twins = (r1, r2, float(self._c12[0]), float(self._c12[1]))
        p_diag = self.stage_P[0].diagonal()
        self._exact = ActiveSetQp(self.coo_r, self.coo_c, (self.m0, self.n0), 0,
                                  1.0 / p_diag, p_diag, twins=twins)

    def values(self, p: np.ndarray, v: np.ndarray, ref: RefSample, ref_velocity: np.ndarray,
               ) -> StepValues:
        """Stage-0 values for positions p, velocities v (N, d) and the reference.

        A fixed, small number of numpy calls whatever N is: the per-axis algebra runs on the
        stacked (2, N d) error with the 2x2 matrices, and every obstacle of a kind is queried
        at once (:meth:`ObstacleTable.halfspaces`). The returned arrays are this layout's
        buffers, valid until the next call (``matrices`` copies them).
        """
        prm = self.params
        N, d, K, M, nu = self.N, self.d, self.K, self.M, self.nu
        gam = self.gamma
        coo, lu, E = self._coo, self._lu, self._E
        # --- CLF (row 0, COO [0, nu + 1))
        np.subtract(p.reshape(-1), ref.positions.reshape(-1), out=E[0])
        np.subtract(v.reshape(-1), ref_velocity.reshape(-1), out=E[1])
        S = self._clf_map @ E  # (6, nu): P E, M'PM E, g, K E
        V = float(np.vdot(E, S[:2]))
        V_nom = float(np.vdot(E, S[2:4]))
        g = S[4]
        u_nom = ref.accelerations.reshape(-1) - S[5]
        nu_s = V if V > 1.0 else 1.0
        np.multiply(g, 1.0 / nu_s, out=coo[:nu])
        lu[1, 0] = ((1.0 - self.alpha) * V - V_nom + float(g @ u_nom)) / nu_s
        # --- box (rows 1..nu): input and next-step velocity, clipped into [-u_max, u_max]
        umax, b1 = self.model.max_input, self.b1
        vfree = (v if self.a11 == 1.0 else self.a11 * v).reshape(-1)
        box = self._box
        np.subtract(self._pm_vmax, vfree, out=box)
        np.multiply(box, 1.0 / b1, out=box)
        np.maximum(box, -umax, out=box)
        np.minimum(box, umax, out=box)
        # --- obstacle slots
        if K > 0:
            H, n = self.table.halfspaces(p)  # (N, L) barrier values, (N, L, d) normals
            slots = select_slots(H, K)
            if slots is not None:
                H, n = gather_slots(slots, H, n)
            nv = einsum("nkd,nd->nk", n, v)
            lo = self._l_obs
            np.multiply(self._cnv3, nv, out=lo)
            lo -= gam * H
            if self.moving:  # the obstacle moves by dt v_o per step: h_s_free -= s dt n'v_o
                vo = self.table.velocities if slots is None else self.table.velocities[slots]
                nvo = einsum("nkd,nkd->nk", n, np.broadcast_to(vo, n.shape))
                lo += self._cvo[:, None, None] * nvo
            np.copyto(lo, -INF, where=H > self.range_obstacle)
            np.multiply(self._c12_4, n, out=self._coo_obs)
        # --- pairs
        if M > 0:
            pv = np.concatenate((p, v), axis=1)
            if self._pair_diff is not None:
                dpv = self._pair_diff @ pv  # (M, 2d) = pv[I] - pv[J]
            else:
                dpv = pv[self.pairs.I[:M]] - pv[self.pairs.J[:M]]
            rd, vd = dpv[:, :d], dpv[:, d:]
            dist = np.sqrt(einsum("md,md->m", rd, rd))
            n = rd / np.maximum(dist, 1e-12)[:, None]
            if dist.min() <= 1e-12:
                n[dist <= 1e-12] = np.eye(d)[0]
            H = dist - self.c_pair
            nv = einsum("md,md->m", n, vd)
            lo = self._l_pair
            np.multiply(self._cnv2, nv, out=lo)
            lo -= gam * H
            np.copyto(lo, -INF, where=H > self.range_pair)
            np.multiply(self._c12_pair, n[None, :, None, :], out=self._coo_pair)
        q = self._q
        if prm.objective == "nominal":
            np.multiply(u_nom, -2.0, out=q[:nu])
        return StepValues(q=q, l=lu[0], u=lu[1], u_nom=u_nom.reshape(N, d), clf_scale=nu_s,
                          coo=coo, perm=self.perm0)

    def active_set_solve(self, vals: StepValues, y0: np.ndarray, max_passes: int = 3
                         ) -> tuple[np.ndarray, np.ndarray, float, int] | None:
        """The stage-0 QP's exact minimiser from the active set that the multipliers y0 mark
        (the previous answer's: rows with y0 < 0 at l, y0 > 0 at u), or None:
        :class:`ActiveSetQp` (z = P^-1 (C' lam - q) on the held rows C; of two parallel twins
        only the binding one is held). Returns (z, y, violation, passes) with the recomputed
        violation <= 1e-6 (the rule for a polished OSQP answer). Why: the guess is the
        previous step's active set (a few rows, rarely changing), so one pass usually
        decides, at a fraction of OSQP's update and solve; OSQP answers whenever the guess
        does not settle."""
        res = self._exact.solve(vals.coo, vals.q, vals.l, vals.u, y0, INF, max_passes)
        if res.status != SOLVED_EXACT or not res.violation <= 1e-6:
            return None
        return res.z, res.y, res.violation, res.passes

    def matrices(self, vals: StepValues, stage: int = 0) -> QpMatrices:
        """The full sparse QP of ``stage`` for these values (for tests and the bench)."""
        P, q, l, u, Ax = self.stage_data(stage, vals)
        A = self.stage_A[stage].copy()
        A.data = Ax.copy()
        return QpMatrices(P=sp.triu(P, format="csc"), q=q.copy(), A=A, l=l.copy(),
                          u=u.copy())


def build_clf_cbf_qp(model: AgentModel, positions: np.ndarray, velocities: np.ndarray,
                     reference: RefSample, obstacles=(), params: ClfCbfParams | None = None,
                     stage: int = 0) -> QpMatrices:
    """The CLF-CBF QP (P, q, A, l, u) of one step, without solving it (see module docstring).

    positions, velocities: (N, d); reference: the slots now (true velocities); obstacles:
    Obstacle objects; stage: 0 (hard), 1 (pair slacks), 2 (pair and obstacle slacks).
    """
    params = params or ClfCbfParams()
    table = ObstacleTable.build(obstacles, model.dim, model.radius, params.backoff)
    pairs = PairPattern(model.n_agents)
    layout = ClfCbfLayout(model, params, table, pairs)
    return layout.matrices(layout.values(np.asarray(positions, float),
                                         np.asarray(velocities, float), reference,
                                         reference.velocities), stage)


def pair_range(model: AgentModel, params: ClfCbfParams) -> float:
    """The effective pair sensing range: sensing_range, at least dt 2 sqrt(d) v_max / gamma."""
    gamma = 1.0 - float(np.exp(-params.cbf_rate * model.dt))
    return max(params.sensing_range,
               model.dt * 2.0 * np.sqrt(model.dim) * model.max_velocity / gamma)


def braking_input(model: AgentModel, p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, d) input that zeroes the next velocity, clipped: u = clip(-(a10 p + a11 v) / b1)."""
    (_, _), (a10, a11) = model.A_axis
    b1 = model.B_axis[1, 0]
    return np.clip(-(a10 * p + a11 * v) / b1, -model.max_input, model.max_input)


class ClfCbfController(Controller):
    """CLF-CBF QP controller (see the module docstring for the formulation)."""

    name = "clf_cbf"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = ClfCbfParams

    def validate_params(self) -> None:
        p = self.params
        if p.objective not in OBJECTIVES:
            raise ParamError("objective", f"must be one of {OBJECTIVES}, got {p.objective!r}")
        check_positive(p, "q_position", "r_input", "clf_slack_weight", "cbf_rate",
                       "sensing_range", "pair_slack_weight", "obstacle_slack_weight", "eps")
        check_positive(p, "q_velocity", "agent_margin", "backoff", "coarse_eps",
                       allow_zero=True)
        if not 0.0 < p.clf_decay <= 1.0:
            raise ParamError("clf_decay", f"must be in (0, 1], got {p.clf_decay!r}")
        check_integer(p, 0, "max_obstacles_per_agent", "all_pairs_max_agents")
        check_integer(p, 1, "max_iter")

    # ------------------------------------------------------------------ run
    def reset(self, setup: ControlSetup) -> None:
        model = setup.model
        if model.dynamics not in self.dynamics:
            raise ParamError("dynamics", f"clf_cbf drives double integrators, not "
                             f"{model.dynamics}")
        self.model = model
        self.table = ObstacleTable.build(setup.obstacles, model.dim, model.radius,
                                         self.params.backoff)
        self._obstacles_ref: Any = setup.obstacles
        self.layout: ClfCbfLayout | None = None
        self.qps: list[OsqpQp | None] = [None, None, None]
        self.rebuilds = 0
        if self.params.agent_barriers and model.n_agents > self.params.all_pairs_max_agents:
            self._pairs_full = False  # pattern from the first positions
        else:
            self._pairs_full = True
            self._build(PairPattern(model.n_agents))

    def _build(self, pairs: PairPattern) -> None:
        self.layout = ClfCbfLayout(self.model, self.params, self.table, pairs)
        self.qps = [None, None, None]
        self._active: np.ndarray | None = None  # stage 0's last exact multipliers
        self._wait = self._backoff = 0  # steps until the guess is tried again, after misses
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # its (z, y): OSQP's start
        prm = self.params
        cap = prm.max_iter if (prm.backup_solver and BACKUP_AVAILABLE) else prm.max_iter_alone
        self.settings = osqp_settings(eps_abs=self.params.eps, eps_rel=self.params.eps,
                                      max_iter=cap,
                                      adaptive_rho_tolerance=self.params.adaptive_rho_tolerance)

    def _qp(self, stage: int, vals: StepValues) -> OsqpQp:
        """The stage's OSQP problem: set up at first use with this step's values, else
        updated with them."""
        lay = self.layout
        assert lay is not None
        qp = self.qps[stage]
        P, q, l, u, Ax = lay.stage_data(stage, vals)
        if qp is None:
            A = lay.stage_A[stage].copy()
            A.data = Ax.copy()
            ce = self.params.coarse_eps
            qp = OsqpQp(P, q, A, l, u, self.settings, coarse_eps=ce if ce > 0 else None,
                        backup=self.params.backup_solver,
                        static_scaling=self.params.static_scaling)
            self.qps[stage] = qp
        else:
            qp.update(q=q, l=l, u=u, Ax=Ax)
        return qp

    def _pair_pattern(self, p: np.ndarray) -> None:
        prm = self.params
        c = 2.0 * self.model.radius + prm.agent_margin
        rng = pair_range(self.model, prm)
        if self.layout is None or not self.layout.pairs.covers(p, rng, c):
            if self.layout is not None:
                self.rebuilds += 1
            self._build(PairPattern(self.model.n_agents, p, 2.0 * rng, c))

    def __call__(self, obs: Observation) -> Command:
        p = np.asarray(obs.positions, float)
        v = np.asarray(obs.velocities, float)
        if obs.obstacles is not self._obstacles_ref:
            self.table.refresh(obs.obstacles)
            self._obstacles_ref = obs.obstacles
        if not self._pairs_full:
            self._pair_pattern(p)
        lay = self.layout
        assert lay is not None
        vals = lay.values(p, v, obs.reference, self._ref_velocity(obs.reference))
        iters, solve_time = 0, 0.0
        statuses = []
        # after a failed guess the next tries wait 1, 2, 4, .. 16 steps (a deadlock changes the
        # active set every step: there a failed try only adds ~0.1 ms to OSQP's time)
        self._wait -= 1
        if self._active is not None and self.params.active_set and self._wait <= 0:
            t0 = time.perf_counter()
            exact = lay.active_set_solve(vals, self._active)
            solve_time = time.perf_counter() - t0
            self._backoff = 0 if exact is not None else min(max(2 * self._backoff, 1), 16)
            self._wait = self._backoff + 1 if self._backoff else 0
            if exact is not None:
                z, y, violation, passes = exact
                self._remember(z, y)
                sol = QpSolution(x=z, y=y, status="solved (active set)", status_val=0,  # no OSQP
                                 iterations=passes, solve_time=solve_time, trusted=True,
                                 violation=violation, infeasible=False, polished=True)
                return self._command(vals, sol, 0, passes, solve_time, [sol.status])
        for stage in (0, 1, 2):
            if stage == 1 and lay.M == 0:
                continue
            if stage == 2 and lay.K == 0:
                continue
            t0 = time.perf_counter()
            qp = self._qp(stage, vals)
            # OSQP's own warm start is stale after active-set steps: start from their answer
            sol = qp.solve(*(self._last if stage == 0 and self._last is not None
                             else (None, None)))
            solve_time += time.perf_counter() - t0
            iters += sol.iterations
            statuses.append(sol.status)
            if sol.trusted:
                # a guess only from an exact (polished) answer: ADMM's multipliers at 1e-5
                # mark too many rows active
                self._active = self._last = None
                if stage == 0 and sol.polished:
                    self._remember(sol.x, sol.y)
                    self._last = None  # OSQP's iterate is current
                return self._command(vals, sol, stage, iters, solve_time, statuses)
        self._active = self._last = None
        return self._fallback(vals, p, v, iters, solve_time, statuses)

    def _remember(self, z: np.ndarray, y: np.ndarray) -> None:
        """The next step's guess: the rows active at this stage-0 answer (by the sign of its
        multipliers y), and the answer as OSQP's warm start should the guess fail."""
        self._active = y
        self._last = (z, y)

    def _ref_velocity(self, ref: RefSample) -> np.ndarray:
        return ref.velocities

    def _hard_violation(self, vals: StepValues, z0: np.ndarray) -> float:
        """Worst violation of the hard rows (all but the soft CLF row 0) by z0 = [u, s],
        recomputed from this step's matrix values (COO sums: A z0 row by row)."""
        lay = self.layout
        assert lay is not None
        az = np.bincount(lay.coo_r, weights=vals.coo * z0[lay.coo_c], minlength=lay.m0)
        return float(max(0.0, np.max(vals.l[1:] - az[1:]), np.max(az[1:] - vals.u[1:])))

    def _command(self, vals: StepValues, sol: Any, stage: int, iters: int,
                 solve_time: float, statuses: list[str]) -> Command:
        lay = self.layout
        assert lay is not None
        umax = self.model.max_input
        x = sol.x
        u = x[: lay.nu]
        slack = float(np.max(x[lay.n0:], initial=0.0)) if stage > 0 else 0.0
        if stage == 0 and np.abs(u).max() <= umax:
            # the wrapper's trust rule already checked every row with this very [u, s]
            violation = float(sol.violation)
        else:
            u = np.minimum(np.maximum(u, -umax), umax)
            violation = self._hard_violation(vals, np.concatenate([u, x[lay.nu: lay.n0]]))
        # A later stage whose input meets every hard row anyway (stage 0 failed numerically,
        # e.g. max iterations, and the slacks stayed at the solver residual) is a solved
        # step: the test is the stage-0 rows' violation, within 1 % of the back-off.
        relaxed = stage > 0 and violation > 0.01 * lay.params.backoff
        if not relaxed:
            slack = 0.0
        info = SolveInfo(status=RELAXED if relaxed else SOLVED,
                         solver_status=statuses[-1], iterations=iters, solve_time=solve_time,
                         slack=slack, violation=violation, fallback=False,
                         message=(f"clf_slack={x[lay.nu]:.3g}" if stage == 0 else
                                  f"stage {stage}: {'pair' if stage == 1 else 'pair+obstacle'}"
                                  f" slack; earlier: {', '.join(statuses[:-1])}"))
        return Command(u=u.reshape(lay.N, lay.d), kind=ACCELERATION, info=info)

    def _fallback(self, vals: StepValues, p: np.ndarray, v: np.ndarray, iters: int,
                  solve_time: float, statuses: list[str]) -> Command:
        lay = self.layout
        assert lay is not None
        u = braking_input(self.model, p, v)
        z0 = np.concatenate([u.ravel(), [0.0]])
        violation = self._hard_violation(vals, z0)
        info = SolveInfo(status=FALLBACK, solver_status=statuses[-1] if statuses else "",
                         iterations=iters, solve_time=solve_time, slack=0.0,
                         violation=violation, fallback=True,
                         message=f"braking fallback after: {', '.join(statuses)}")
        return Command(u=u, kind=ACCELERATION, info=info)
