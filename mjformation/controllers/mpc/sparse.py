"""Sparse linear MPC with tangent-plane half-spaces and a braking terminal set (the default MPC).

One QP per control step over the predicted states X_1..X_h (N 2d each) and inputs
U_0..U_{h-1} (N d each) (and, in the L1 QP, one slack sigma_ij >= 0 per agent i, step j):

    minimise  sum_{j=1..h} w_p |p_j - r_j|^2 + w_v |v_j - rv_j|^2  (j = h: see terminal_cost)
              + sum_{j=0..h-1} w_u |u_j - a_j|^2                    (a_j = 0 without feedforward)
              + rho sum sigma + sum sigma^2
    s.t.      X_{j+1} = A X_j + B U_j,  X_0 = x(k)                  (dynamics, equality)
              |U_j| <= u_max;  |v_j| <= vbar_j = max(v_max, a11^j |v(k)| - j b1 u_max)  (j >= 1)
              n_{ijs}' p_{ij} + sigma_ij >= b_{ijs}                  (obstacle slot s, j < h)
              n_{is}' p_{ih} >= b_{is},  n_{is}' (p_{ih} + tau_i v_{ih}) >= b_{is}   (terminal)
              n_{jm}' (p_{Ij} - p_{Jj}) + sigma_Ij + sigma_Jj >= c   (pair m, j < h)
              n_m' P_I - mu_m >= c/2,  mu_m - n_m' P_J >= c/2            (pair m, terminal)
                 for P_I in {p_Ih, p_Ih + tau_I v_Ih}, P_J likewise
              sigma >= 0

with c = 2 r + m_a + backoff. The QP is solved in error coordinates E_j = X_j - R_j,
W_j = U_j - a_j (R_j = [r_j; rv_j]): the dynamics rows become
E_{j+1} - A E_j - B W_j = A R_j + B a_j - R_{j+1} (E_0 = x(k) - R_0 is data, not a variable),
bounds and half-spaces are shifted by the reference, so OSQP's relative tolerance means the
same thing anywhere in the scene and the warm start carries over between steps.
r_j, rv_j, a_j: the reference at step k + j from ``setup.preview`` (true velocities; past the
end the platform extrapolates). terminal_cost ``stage`` weighs X_h like the stages;
``lqr`` uses the per-axis DARE matrix P of (A, B, diag(w_p, w_v), w_u), so without active
constraints the first input equals the infinite-horizon LQR input for every h (tested).

**Braking terminal set (recursive feasibility).** Proportional braking u = -beta v,
beta = min(a / |v|_inf, a11 / b1) (a = u_max, see :func:`qp_barriers.ray_braking`), keeps an
agent on the ray p + s v and respects |u|_inf <= a and the velocity bounds. With the
look-ahead tau of :func:`qp_barriers.braking_lookahead` (double integrator:
tau = max(V, a dt) / a - dt / 2 for |v_h|_inf <= V = max_c vbar_h), one braking step maps the
segment S = [p, p + tau v] into itself, so if both ends of S lie in a convex safe set the
whole braking trajectory stays in it forever. The terminal rows put both ends of S_i in the
half-space that separates S_i from each slotted inflated obstacle, and for a pair put S_I and
S_J on either side of one plane n' x = mu_m at distance c (so every p_I(t) - p_J(t) of the two
braking trajectories, which lies in S_I - S_J, is separated); the offset mu_m keeps these four
rows linearly independent (the four vertex rows of S_I - S_J are not).

Candidate and linearisation. The planes are linearised at the *candidate*: the previous plan
shifted by one step with one braking step appended (X_2..X_h, brake(X_h)), or, without a
previous plan, the braking trajectory from x(k). Point rows (j < h) use the tangent plane at
the candidate position (``halfspace(p_bar, inflate = m_o + r + backoff)``: exact there, so it
holds at the candidate whenever the candidate clears the inflated obstacle); the terminal rows
use the plane through the point s of the candidate's segment S nearest to the obstacle (its
normal separates all of S, :meth:`ObstacleSet.segment_distance_gradient`), and for pairs the
normal through the closest points of the two segments (:func:`qp_barriers.segment_closest`).
By construction the candidate meets every row of the new QP: its positions X_2..X_h cleared
the old rows, hence the inflated obstacles, and its new segment lies in the old one. So on the
exact plant (no disturbance), from a start whose braking segments are clear, the hard QP stays
feasible at every step, for every horizon h >= 1 (including h = 1, where the QP is the
terminal set alone), provided each obstacle the candidate could reach holds a slot
(``max_obstacles_per_agent`` and ``obstacle_range`` large enough) and moving obstacles are not
involved (their planes are moved by j dt v_o, but the braking argument assumes a static set).
``terminal_braking: false`` drops the terminal rows (point rows at every step, as before).

**Soft rows (exact L1 penalty), solved hard-first.** The slack sigma_ij relaxes all of agent
i's rows at step j with linear weight rho. Each step first solves the hard QP (no slacks: the
rho = infinity limit of the exact penalty) and solves the L1 QP only when OSQP does not
return a trusted hard answer. Why: the multipliers of planes on the next positions are large
(the input moves p_{k+1} by only dt^2/2 u), so an exact rho dominates OSQP's cost scaling.

What MPC guarantees: a step reported ``solved`` (hard QP, or L1 QP with all slacks <=
``slack_tolerance``) has its planned next position inside every half-space, so on the exact
linear plant without noise the next sample is clear of every inflated convex obstacle that
had a slot and of every pair (within the QP tolerance, absorbed by the 1e-3 back-off). When
neither QP gives a trusted hard answer, the candidate itself is returned if it meets every
row of the hard QP (``fallback``, safe for the same reason); then a ``relaxed`` L1 answer
(SolveInfo.slack = its largest slack [units], no guarantee); then proportional braking
(``fallback``). Nothing is claimed between samples.

Two QP forms: ``sparse`` (the states are variables, the dynamics equality rows) and
``condensed`` (the states eliminated, :class:`CondensedMpcProblem`); ``auto`` picks condensed
for h <= 3 (about half the ADMM iterations there) and sparse above. After a trusted solve the
plan is checked against every obstacle and pair, also those without an active row, and
re-linearised and solved once more if it enters one.

OSQP (see :mod:`qp_osqp`): two-phase, capped at ``max_iter`` (150) iterations per phase with
the interior-point backup for stalls, warm-started from the candidate (error coordinates) and
the shifted multipliers; settings in :class:`MpcParams`. When the coarse phase's polishing
fails, the hard QP is first solved exactly by :meth:`MpcProblem.refine` (an active-set
iteration on the inputs, the states eliminated through the dynamics rows, from OSQP's
iterate; its KKT point is checked, then trusted by the same rule as a polished answer). Why:
the braking plans slide along the obstacles, so many point rows are active or nearly active
(slack ~1e-3) with alternating multipliers, and at the terminal step both ends of the
braking segment touch the plane; the coarse iterate cannot tell them apart, OSQP's polishing
then guesses a wrong active set, and ADMM needed > 150 iterations plus the backup on 75 of
the 200 wave_many steps (h = 10; now 2-7). For h = 1 (condensed) a slot's point and
look-ahead rows are parallel rows on the one input, so the looser of the two gets l = -inf
(:meth:`CondensedMpcProblem._drop_implied_rows`, the same feasible set): two parallel active
rows made the KKT system singular.

Active set first (``active_set``, :meth:`MpcController._active_set_solve`): before OSQP, the
hard QP is solved by the same :meth:`MpcProblem.refine` from the previous step's active set
(the rows whose multipliers, of an exact answer, shifted like the candidate, are non-zero);
kept only when its KKT point is checked in the full space and the recomputed violation of
every row is <= 1e-6 (the rule for a polished OSQP answer), else OSQP solves the step as
before (warm-started with those multipliers). Why: the active set moves little from step to
step, and on wave_many the guess answers 184 of 200 steps at h = 10 (2.6 passes on
average, ~0.27 ms, against ~0.8 ms for OSQP's update, refactorisation and solve plus the
refinement) and 199 of 200 at h = 1 (~0.05 ms in numpy; the condensed form's passes are now
one compiled call, :mod:`~mjformation.qp.active_set`, ~5 us). The answers are exact
minimisers, so the
closed loop equals the OSQP one to 2e-6 (h = 10) / 2e-14 (h = 1) in position.
SolveInfo.solver_status ``solved (active set)``, iterations 0. SolveInfo.violation: the worst
violation of the QP's rows by the returned solution, recomputed from the matrices (the trust
rule's check). The derivation of tau, the recursive-feasibility argument and the measurements
are in docs/controllers-qp.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dgesv as _dgesv

from mjformation.controllers.barriers import (
    Braking,
    ObstacleTable,
    PairPattern,
    gather_slots,
    segment_closest,
    select_slots,
    unit_pairs,
)
from mjformation.controllers.base import Controller
from mjformation.controllers.clf_cbf import QpMatrices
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
from mjformation.qp.active_set import SOLVED as EXACT_SOLVED
from mjformation.qp.active_set import ActiveSetQp
from mjformation.qp.osqp import (
    BACKUP_AVAILABLE,
    OsqpQp,
    PatternRows,
    QpSolution,
    csc_with_map,
    osqp_settings,
)
from mjformation.qp.riccati import dlqr

# the ufuncs' reductions called directly: ndarray.max / .min / .any add a Python wrapper of
# ~0.5-1 us per call (the same results; ~15 such calls per MPC step)
_amax, _amin, _any = np.maximum.reduce, np.minimum.reduce, np.logical_or.reduce

INF = np.inf
TERMINAL_COSTS = ("stage", "lqr")
FORMULATIONS = ("auto", "sparse", "condensed")
CONDENSED_MAX_HORIZON = 3  # formulation auto: condensed up to this horizon (measured)


@dataclass(frozen=True)
class MpcCostParams:
    """The MPC problem ``mpc`` and ``mpc_nlp`` share (one definition, so their defaults
    cannot drift apart): horizon: h >= 1 steps; position_weight, velocity_weight,
    input_weight: w_p, w_v, w_u; feedforward: penalise u - a_ref instead of u;
    terminal_cost: ``stage`` or ``lqr``; agent_barriers: add pair rows; agent_margin
    [units]: m_a; backoff [units]: added to every inflation."""

    horizon: int = 10
    position_weight: float = 10.0
    velocity_weight: float = 1.0
    input_weight: float = 1.0
    feedforward: bool = True
    terminal_cost: str = "stage"
    agent_barriers: bool = True
    agent_margin: float = 0.1
    backoff: float = 1e-3

    def validate(self) -> None:
        check_integer(self, 1, "horizon")
        if self.terminal_cost not in TERMINAL_COSTS:
            raise ParamError("terminal_cost", f"must be one of {TERMINAL_COSTS}, got "
                                              f"{self.terminal_cost!r}")
        check_positive(self, "position_weight", "input_weight")
        check_positive(self, "velocity_weight", "agent_margin", "backoff", allow_zero=True)


@dataclass(frozen=True)
class MpcParams(MpcCostParams):
    """Parameters of ``mpc`` (scenario section ``mpc:``): those of :class:`MpcCostParams`
    and

    terminal_braking: the braking terminal rows (recursive feasibility, module docstring);
    obstacles: add obstacle rows; max_obstacles_per_agent: slots per agent and step;
    obstacle_range [units]: obstacles whose barrier value at the linearisation point is within
    this get rows; pair_range [units]: pairs whose linearised distance minus 2 r + m_a is
    within this get rows; slack_weight: rho, the L1 weight of the per-(agent, step) slack;
    slack_tolerance [units]: slacks above it make the step ``relaxed``; relinearize: extra
    linearise-and-solve passes per step; all_pairs_max_agents: see clf_cbf; eps: OSQP
    eps_abs = eps_rel; max_iter: OSQP iteration cap per phase when the interior-point backup
    is available (``backup_solver`` and Clarabel installed), max_iter_alone: the cap
    without it (a stall then goes to the fallback ladder, so OSQP gets longer); rho,
    adaptive_rho: OSQP's initial ADMM step and its adaptation; coarse_eps: tolerance of a
    first, polished ADMM pass, followed by the exact refinement when OSQP's polishing fails
    (0: a single pass at eps), see :class:`qp_osqp.OsqpQp` and :meth:`MpcProblem.refine`
    (1e-2: the pass only has to find the active set; 1e-3 cost 0.2 ms more per step on
    wave_many, same answers); scaling: OSQP's Ruiz equilibration passes (0: off; they are
    redone at every matrix update; 3: measured 0.1 ms per step less than OSQP's 10 at
    h = 10, iterations unchanged; 0-1 need more iterations); check_termination:
    OSQP's termination-check interval [iterations]; adaptive_rho_tolerance: OSQP's (2);
    dual_warm_start: start OSQP's multipliers from the previous ones shifted like the plan;
    formulation: ``sparse``, ``condensed`` or ``auto`` (condensed for h <= 3);
    backup_solver: solve a stalled QP once with Clarabel (if installed); static_scaling:
    equilibrate once instead of at every matrix update (see :class:`qp_osqp.OsqpQp`);
    active_set: solve the hard QP first exactly from the previous step's active set (the
    shifted multipliers of an exact answer, :meth:`MpcController._active_set_solve`), OSQP
    only when that does not settle.
    """

    terminal_braking: bool = True
    obstacles: bool = True
    max_obstacles_per_agent: int = 8
    obstacle_range: float = 5.0
    pair_range: float = 5.0
    slack_weight: float = 1000.0
    slack_tolerance: float = 1e-4
    relinearize: int = 0
    all_pairs_max_agents: int = 20
    eps: float = 1e-5
    max_iter: int = 150
    max_iter_alone: int = 4000
    rho: float = 0.1
    adaptive_rho: bool = True
    coarse_eps: float = 1e-2
    adaptive_rho_tolerance: float = 2.0
    scaling: int = 3
    check_termination: int = 5
    dual_warm_start: bool = True
    formulation: str = "auto"
    backup_solver: bool = True
    static_scaling: bool = False
    active_set: bool = True




@dataclass
class Linearisation:
    """The safety rows of one step in absolute coordinates (shared by the hard and L1 QPs).

    obstacle: n (h, N, K, d), b (h, N, K), active (h, N, K), slot (h, N, K) obstacle index
    (step h: the segment plane, also used by the terminal look-ahead rows);
    pair: n (h, M, d), active (h, M) (step h: the segment-segment normal);
    p_bar (h, N, d): the linearisation points (the candidate's positions); tau (N,) [s];
    identity_slots: slot k holds obstacle k or nothing (at most K obstacles, no gathering).
    """

    obstacle_normal: np.ndarray | None
    obstacle_offset: np.ndarray | None
    obstacle_active: np.ndarray | None
    obstacle_slot: np.ndarray | None
    pair_normal: np.ndarray | None
    pair_active: np.ndarray | None
    p_bar: np.ndarray
    tau: np.ndarray
    identity_slots: bool = False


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
    (row 4 = row 2 + row 3 - row 1), which left OSQP's polishing with a singular active set
    and ADMM with thousands of iterations in tight squeezes.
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
        self._Hch_inv: np.ndarray | None = None  # :meth:`refine`'s constants, at first use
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
        self.A, self.perm = csc_with_map(self.coo_r, self.coo_c, (self.m, self.nz))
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
        R, A = self.R, self.a
        R[:, :, :d] = r_p
        R[:, :, d:] = r_v
        if a is None:
            A[:] = 0.0
        else:
            A[:] = a
        #   E_{j+1} - A E_j - B W_j = A R_j + B a_j - R_{j+1}  (a00 = 1, a10 = 0)
        dyn = self.l_dyn
        dyn[1:, :, :d] = (R[1:-1, :, :d] + self.a01 * R[1:-1, :, d:] + self.b0 * A[1:]
                          - R[2:, :, :d])
        dyn[1:, :, d:] = self.a11 * R[1:-1, :, d:] + self.b1 * A[1:] - R[2:, :, d:]
        self.u_dyn[1:] = dyn[1:]
        umax = self.model.max_input
        np.subtract(-umax, A, out=self.l_ub)
        np.subtract(umax, A, out=self.u_ub)
        if not self.params.feedforward and a is not None and np.any(a):
            q = self.q.copy()
            q[self.nx: self.nx + self.nu] = 2.0 * self.wu * A.ravel()
            return q
        return self.q

    def set_state(self, p: np.ndarray, v: np.ndarray, vb: np.ndarray | None = None,
                  tau: np.ndarray | None = None) -> None:
        """The rows that depend on x(k): step-0 dynamics (A x + B a_0 - R_1), the velocity
        bounds vbar_j (``vb`` (h, N, d)) and the look-ahead tau_i (N,) (both computed here
        unless given; call after :meth:`set_reference`)."""
        d, h = self.d, self.h
        R, A = self.R, self.a
        dyn = self.l_dyn
        dyn[0, :, :d] = p + self.a01 * v + self.b0 * A[0] - R[1, :, :d]
        dyn[0, :, d:] = self.a11 * v + self.b1 * A[0] - R[1, :, d:]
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
        A = self.A.copy()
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

    def hard_violation(self, z: np.ndarray) -> float:
        """Worst violation of the hard rows (dynamics, input, velocity) by z."""
        return float(self.row_violations(z)[: self.m_hard].max(initial=0.0))

    # ------------------------------------------------------------------ refinement
    def _to_channels(self, e: np.ndarray) -> np.ndarray:
        """State-ordered (nx,) -> (2h, N d): row (j, p / v), column (agent i, axis k)."""
        N, d, h = self.N, self.d, self.h
        return e.reshape(h, N, 2, d).transpose(0, 2, 1, 3).reshape(2 * h, N * d)

    def _from_channels(self, c: np.ndarray) -> np.ndarray:
        N, d, h = self.N, self.d, self.h
        return c.reshape(h, 2, N, d).transpose(0, 2, 1, 3).reshape(-1)

    def _reduction(self) -> None:
        """Constant parts of :meth:`refine`. Every (agent, axis) channel is the same chain
        e_j = A e_{j-1} + B w_{j-1} + c_j, so per channel (2h states, h inputs) the dynamics
        rows M_E e + M_W w = c give e = G w + Phi c, Phi = M_E^-1, G = -Phi M_W (the condensed
        form has no states), the reduced Hessian H_ch = [G; I]' P_ch [G; I] of one channel's
        inputs (P_ch: the cost of one channel; the same for all) and its inverse; Z (nx, nu),
        the dense map W -> E, for the few state columns a row touches; the rows' entries in
        row order; the plane offsets' entries as (M, 4) tables (mu_m sits in the 4 terminal
        rows of pair m)."""
        nx, nu, nm, h, N, d = self.nx, self.nu, self.n_m, self.h, self.N, self.d
        Pf = sp.coo_matrix(self.P + sp.triu(self.P, 1).T)
        self._P_coo = (Pf.row.astype(np.intp), Pf.col.astype(np.intp), Pf.data)
        Pd = Pf.tocsr()
        iw = nx + np.arange(h) * N * d  # channel 0's inputs
        if nx:
            A = np.array(self.model.A_axis, float)
            B = np.array(self.model.B_axis, float)[:, 0]
            ME = np.eye(2 * h)
            MW = np.zeros((2 * h, h))
            for j in range(h):
                MW[2 * j: 2 * j + 2, j] = -B
                if j:
                    ME[2 * j: 2 * j + 2, 2 * j - 2: 2 * j] = -A
            self._Phi = np.linalg.inv(ME)
            self._G = -self._Phi @ MW  # (2h, h)
            ie = np.ravel([[self.xi(j, 0, 0), self.xi(j, 0, d)] for j in range(1, h + 1)])
            idx = np.concatenate([ie, iw])
            GI = np.vstack([self._G, np.eye(h)])
            Hch = GI.T @ Pd[idx][:, idx].toarray() @ GI
            Z = np.zeros((h, N, 2, d, h, N, d))
            for i in range(N):
                for k in range(d):
                    Z[:, i, :, k, :, i, k] = self._G.reshape(h, 2, h)
            self._Z = Z.reshape(nx, nu)
        else:
            Hch = Pd[iw][:, iw].toarray()
        self._Hch_inv = np.linalg.inv(Hch)
        w1 = nx + nu
        mu = np.flatnonzero((self.coo_c >= w1) & (self.coo_c < w1 + nm))
        # by column, then coefficient: (M, 4) = the two rows mu <= .. (-1), the two mu >= ..
        mu = mu[np.lexsort((self.coo[mu], self.coo_c[mu]))].reshape(nm, 4)
        self._mu_rows, self._mu_coef = self.coo_r[mu], self.coo[mu]
        assert np.all(self._mu_coef == [-1.0, -1.0, 1.0, 1.0])
        self._ineq = np.arange(self.m) >= nx
        # the active rows of A (numpy passes, sparse form), from a dense copy while A is small
        self._rows = PatternRows(self.coo_r, self.coo_c, (self.m, self.nz), 8192)
        # the rows holding the offsets lie in one block: one test says no offset is held
        self._mu_span = ((int(self._mu_rows.min()), int(self._mu_rows.max()) + 1) if nm
                         else (0, 0))
        # h = 1: H^-1 is one number per channel (a scalar product, the same bits as matmul)
        self._hinv_scalar = float(self._Hch_inv[0, 0]) if h == 1 else None
        self._exact = None
        if not nx:  # condensed: the compiled passes (W = z[:nu], H = kron(H_ch, I_Nd))
            Hw = Pf.tocsr()[:nu, :nu].toarray()
            if h == 1:
                hinv, hess = np.full(nu, self._hinv_scalar), np.diag(Hw).copy()
            else:
                hinv, hess = np.kron(self._Hch_inv, np.eye(N * d)), Hw
            self._exact = ActiveSetQp(self.coo_r, self.coo_c, (self.m, self.nz), 0, hinv, hess,
                                      candidates=self._ineq, mu_rows=self._mu_rows,
                                      mu_coef=self._mu_coef, mu_col0=nu)
        # read-only constants of every refine call (never written: only read or re-bound)
        self._mu_first = self._mu_rows[:, 0].copy()
        self._no_held = np.zeros(nm, bool)
        self._no_used = np.zeros(0, np.intp)

    def _hinv(self, w: np.ndarray) -> np.ndarray:
        """H^-1 applied to input-ordered rows w (..., nu) (channel by channel)."""
        if self._hinv_scalar is not None:
            return self._hinv_scalar * w
        sh = w.shape
        t = w.reshape(-1, self.h, self.N * self.d)
        return np.matmul(self._Hch_inv, t).reshape(sh)

    def refine(self, x: np.ndarray | None, y: np.ndarray | None, q: np.ndarray, l: np.ndarray,
               u: np.ndarray, max_passes: int = 6,
               guess: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, bool, float] | None:
        """The exact minimiser (z, y) of the hard QP with data (q, l, u) and this step's
        values, by a primal-dual active-set iteration from OSQP's iterate (x, y), or None;
        then also a flag (the start guess was already the optimal active set) and the worst
        row violation of z. The condensed form runs the compiled passes of
        :mod:`~mjformation.qp.active_set` (no states: the module's QP as it is); the
        sparse form runs the same passes here in numpy.

        With the states eliminated (E = Z W + F, :meth:`_reduction`) and the active rows
        held at their active bound, C_W W + C_mu mu = b (b = l or u; C_W = C_E Z + C_W and
        b -= C_E F), the KKT conditions of min 1/2 W'HW + g'W (g = [Z; I]'(P z_F + q),
        z_F = [F, 0, 0]) are W = H^-1 (C_W' lam - g) and

            [[C_W H^-1 C_W', C_mu], [C_mu', 0]] [lam; mu] = [b + C_W H^-1 g; g_mu]

        (mu only where an active row holds it; a free mu goes midway into its interval: it
        has no cost; lam >= 0 on l-active rows, <= 0 on u-active ones, y = -lam). Start: OSQP's
        own guess (l-active where A z - l < -y, u-active where u - A z < y), or ``guess`` (m,)
        multipliers (x, y unused; the controller's active-set-first solve: the previous exact
        answer's, shifted): l-active where < -1e-9 max(1, |guess|_inf), u-active where > that,
        and only rows with a finite bound there. In the sparse form, small QPs (m nz <= 8192)
        read the active rows off a dense copy of A instead of one gather per pass. Each pass
        drops the row whose multiplier has the most wrong sign and adds the violated ones; it
        ends when neither exists (primal and dual feasible, complementary), or gives up after
        ``max_passes`` or on a (nearly) dependent active set (e.g. an agent wedged between two
        obstacles: more active rows than inputs). The answer is checked once more in the full
        space: the stationarity P z + q + A'y = 0 (dynamics multipliers recovered from the state
        columns) to 1e-7 relative; the caller's trust rule then reads the rows' violation. Why:
        when OSQP's polishing fails, ADMM needs hundreds of iterations to tell a nearly active
        row (slack ~1e-3: a low-authority step-1 row, or the point row of step h beside the
        active look-ahead row, the two ends of the braking segment) from an active one, or to
        settle multipliers that alternate along a chain of active point rows; a few exact passes
        do it (median 2, ~0.25 ms for h = 10 on wave_many).
        """
        if self._Hch_inv is None:
            self._reduction()
        nx, nu, nm, m = self.nx, self.nu, self.n_m, self.m
        w0, w1 = nx, nx + nu
        coo = self.coo
        ineq = self._ineq
        if guess is None:  # OSQP's guess from its iterate, as +-1 multipliers
            az = np.bincount(self.coo_r, weights=coo * x[self.coo_c], minlength=m)
            guess = (u - az < y).astype(float) - (az - l < -y)
        if self._exact is not None:  # condensed
            res = self._exact.solve(coo, q, l, u, guess, 1e6, max_passes)
            if res.status != EXACT_SOLVED:
                return None
            return res.z, res.y, res.first, res.violation
        # (a row whose bound is infinite, out of range, cannot be held)
        tol = 1e-9 * max(1.0, float(_amax(np.abs(guess), initial=0.0)))
        lo = ineq & (guess < -tol) & (l > -INF)
        hi = ineq & (guess > tol) & (u < INF)
        # the sparse form: the same passes in numpy, with the states eliminated per channel
        zf = np.zeros(self.nz)
        pr, pc, pv = self._P_coo
        zf[:nx] = self._from_channels(self._Phi @ self._to_channels(l[:nx]))  # F
        g = np.bincount(pr, weights=pv * zf[pc], minlength=self.nz) + q
        gw = g[w0:w1] + (self._G.T @ self._to_channels(g[:nx])).ravel()
        hg = self._hinv(gw)
        big = None  # 1e6 max(1, |g|_inf), only needed when the solution exceeds 1e6
        rows = self._rows
        rows.load(coo)
        mu_rows = self._mu_rows
        mu_a, mu_b = self._mu_span
        # offsets whose rows have bounds (the pair in range: all four rows); the others stay 0
        bounded = np.isfinite(l[self._mu_first])
        free_all = bounded.nonzero()[0]  # the free offsets while no active row holds one
        any_bounded = len(free_all) > 0
        no_held = self._no_held
        used = held = self._no_used
        first = True  # the start guess is the optimal active set
        for _ in range(max_passes):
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
            if not smax <= 1e6 and big is None:
                big = 1e6 * max(1.0, float(np.abs(g).max()))
            if info != 0 or not (smax <= 1e6 or smax <= big):
                # a (nearly) dependent active set (e.g. an agent wedged between obstacles:
                # more active rows than inputs): left to ADMM and the interior-point backup
                return None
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
                out = self._refined_duals(z, q, R, lam)
                if out is None:
                    return None
                return (*out, first, float(_amax(self.row_violations(out[0]), initial=0.0)))
            first = False
            if wrong:
                worst = R[np.argmin(slam)]
                lo[worst] = hi[worst] = False
            if violated:
                lo |= viol & (dl > 1e-9)
                hi |= viol & (du > 1e-9)
        return None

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

    def _refined_duals(self, z: np.ndarray, q: np.ndarray, R: np.ndarray, lam: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray] | None:
        """(z, y) in OSQP's sign convention (P z + q + A'y = 0; y <= 0 on l-active rows):
        y = -lam on the active rows R, the dynamics multipliers from the state columns
        (M_E' y_dyn = -(P z + q + A_R' y_R)_E, per channel with Phi'), and None unless the
        whole stationarity residual is below 1e-7 of its largest term."""
        nx = self.nx
        y = np.zeros(self.m)
        y[R] = -lam
        pr, pc, pv = self._P_coo
        grad = np.bincount(pr, weights=pv * z[pc], minlength=self.nz) + q
        aty = np.bincount(self.coo_c, weights=self.coo * y[self.coo_r], minlength=self.nz)
        r = self._to_channels(grad[:nx] + aty[:nx])
        y[:nx] = -self._from_channels(self._Phi.T @ r)
        aty = np.bincount(self.coo_c, weights=self.coo * y[self.coo_r], minlength=self.nz)
        scale = max(1.0, float(np.abs(grad).max()), float(np.abs(aty).max()))
        if np.abs(grad + aty).max() > 1e-7 * scale:
            return None
        return z, y


class CondensedMpcProblem(MpcProblem):
    """The same QP as :class:`MpcProblem` with the states eliminated (for short horizons).

    Per axis component c (agent i, axis k), E_j = sum_{t<j} G_{j,t} W_t + F_j with
    G_{j,t} = A^{j-1-t} B = [g_p; g_v] and the free response F_j = A^j E_0 +
    sum_{t<j} A^{j-1-t} delta_t (delta_t = A R_t + B a_t - R_{t+1}, the reference defect), so
    the variables are W_0..W_{h-1} (at t N d + i d + k) | sigma, the dynamics are exact by
    construction and every row is written on the inputs: input box | velocity box
    sum g_v W in [-vbar, vbar] - rv - F_v | obstacle, look-ahead, pair and terminal pair rows
    with the coefficients n g_p (and n (g_p + tau g_v) at the look-ahead points) | sigma >= 0.
    The cost Hessian kron(H, I_{N d}), H = 2 (sum_j G_j' Q_j G_j + w_u I), is constant; its
    linear term 2 G' Q F follows the state. Measured on wave_many (MPC h = 1, 2, 3) OSQP needs
    about half the ADMM iterations of the sparse form; for h = 10 the dense lower-triangular
    rows make it slower, hence ``formulation: auto`` (condensed for h <= 3).
    """

    def _pattern(self) -> None:
        N, d, h, K, M, T = self.N, self.d, self.h, self.K, self.M, self.T
        Nd = N * d
        soft = self.n_s > 0
        A, B = self.model.A_axis, self.model.B_axis[:, 0]
        # G[j, t] (j = 1..h at index j - 1, t < j) and the free-response map
        Apow = [np.eye(2)]
        for _ in range(h):
            Apow.append(A @ Apow[-1])
        G = np.zeros((h, h, 2))
        for j in range(1, h + 1):
            for t in range(j):
                G[j - 1, t] = Apow[j - 1 - t] @ B
        self.G = G
        # F (2h, Nd) = Phi @ [e0 (2, Nd); delta (2h, Nd)], rows (j, p / v)
        Phi = np.zeros((2 * h, 2 + 2 * h))
        for j in range(1, h + 1):
            Phi[2 * (j - 1): 2 * j, :2] = Apow[j]
            for t in range(j):
                Phi[2 * (j - 1): 2 * j, 2 + 2 * t: 4 + 2 * t] = Apow[j - 1 - t]
        self.Phi = Phi
        # E (2h, Nd) = Gfull (2h, h) @ W (h, Nd) + F
        self.Gfull = G.transpose(0, 2, 1).reshape(2 * h, h)
        self.nx, self.nu = 0, h * Nd
        self.nz = self.nu + self.n_m + self.n_s
        wi = lambda t, i, k: (t * N + i) * d + k  # noqa: E731
        coo = _Coo()
        r = 0
        self.row_u = r
        coo.add(np.arange(self.nu), np.arange(self.nu), 1.0)
        r += self.nu
        self.row_v = r  # row (j, c): sum_{t<j} g_v(j, t) W_{t, c}
        jj, tt, cc = [], [], []
        for j in range(1, h + 1):
            for t in range(j):
                jj.append(np.full(Nd, j))
                tt.append(np.full(Nd, t))
                cc.append(np.arange(Nd))
        jj, tt, cc = np.concatenate(jj), np.concatenate(tt), np.concatenate(cc)
        coo.add(r + (jj - 1) * Nd + cc, tt * Nd + cc, G[jj - 1, tt, 1])
        r += h * Nd
        self.m_hard = r
        # obstacle rows (j, i, s): entries (t < j, k), value n[j, i, s, k] g_p(j, t)
        self.row_o = r
        e = [x.ravel() for x in np.meshgrid(np.arange(1, h + 1), np.arange(N), np.arange(K),
                                            np.arange(h), np.arange(d), indexing="ij")]
        keep = e[3] < e[0]
        Jo, Io, So, To, Ko = (x[keep] for x in e)
        ro = r + ((Jo - 1) * N + Io) * K + So
        self.v_on = coo.add(ro, wi(To, Io, Ko))
        self._on_n = (((Jo - 1) * N + Io) * K + So) * d + Ko  # index into n (h, N, K, d)
        self._on_g = (Jo - 1) * h + To  # index into g_p (h, h)
        if soft and K:
            g = np.meshgrid(np.arange(1, h + 1), np.arange(N), np.arange(K), indexing="ij")
            Jr, Ir, Sr = (x.ravel() for x in g)
            coo.add(r + ((Jr - 1) * N + Ir) * K + Sr, self.si(Jr, Ir), 1.0)
        r += h * N * K
        # terminal look-ahead rows (i, s): entries (t, k), n_k (g_p(h, t) + tau_i g_v(h, t))
        self.row_q = r
        self.n_q = N * K if T else 0
        if self.n_q:
            e = [x.ravel() for x in np.meshgrid(np.arange(N), np.arange(K), np.arange(h),
                                                np.arange(d), indexing="ij")]
            Iq, Sq, Tq, Kq = e
            self.v_oq = coo.add(r + Iq * K + Sq, wi(Tq, Iq, Kq))
            self._oq_n = (((h - 1) * N + Iq) * K + Sq) * d + Kq
            self._oq_c = Iq * h + Tq  # index into the (N, h) coefficient table
            if soft:
                g = np.meshgrid(np.arange(N), np.arange(K), indexing="ij")
                coo.add(r + g[0].ravel() * K + g[1].ravel(), self.si(h, g[0].ravel()), 1.0)
        r += self.n_q
        # pair rows (j, m), j = 1..hp: +-n_k g_p(j, t) on W_{t, I k} / W_{t, J k}
        self.row_p = r
        PI, PJ = self.pairs.I[:M], self.pairs.J[:M]
        hp = self.hp
        e = [x.ravel() for x in np.meshgrid(np.arange(1, hp + 1), np.arange(M), np.arange(2),
                                            np.arange(h), np.arange(d), indexing="ij")]
        keep = e[3] < e[0]
        Jp, Mp, Sp, Tp, Kp = (x[keep] for x in e)
        agent = np.where(Sp == 0, PI[Mp] if M else Mp, PJ[Mp] if M else Mp)
        self.v_pn = coo.add(r + (Jp - 1) * M + Mp, wi(Tp, agent, Kp))
        self._pn_n = ((Jp - 1) * M + Mp) * d + Kp
        self._pn_g = (Jp - 1) * h + Tp
        self._pn_s = np.where(Sp == 0, 1.0, -1.0)
        if soft and M:
            g = np.meshgrid(np.arange(1, hp + 1), np.arange(M), indexing="ij")
            Jr, Mr = (x.ravel() for x in g)
            coo.add(np.concatenate([r + (Jr - 1) * M + Mr] * 2),
                    np.concatenate([self.si(Jr, PI[Mr]), self.si(Jr, PJ[Mr])]), 1.0)
        r += hp * M
        # terminal pair rows (k, m): sign_k n_k (g_p + a_k tau g_v)(h, t) on W_{t, agent k}
        # and -+1 on mu_m (see MpcProblem)
        self.row_t = r
        self.n_t = 4 * M if T else 0
        if self.n_t:
            e = [x.ravel() for x in np.meshgrid(np.arange(4), np.arange(M), np.arange(h),
                                                np.arange(d), indexing="ij")]
            Ct, Mt, Tt, Kt = e
            agent = np.where(Ct < 2, PI[Mt], PJ[Mt])
            self.v_pt = coo.add(r + Ct * M + Mt, wi(Tt, agent, Kt))
            self._pt_n = ((h - 1) * M + Mt) * d + Kt
            self._pt_t, self._pt_k, self._pt_agent = Tt, Ct, agent
            gt = np.meshgrid(np.arange(4), np.arange(M), indexing="ij")
            Cr, Mr = (x.ravel() for x in gt)
            coo.add(r + Cr * M + Mr, self.mi(Mr), np.where(Cr < 2, -1.0, 1.0))
            if soft:
                coo.add(r + Cr * M + Mr, self.si(h, np.where(Cr < 2, PI[Mr], PJ[Mr])), 1.0)
        r += self.n_t
        self._finish_pattern(coo, r)
        self.R = np.zeros((h + 1, N, 2 * d))
        self.a = np.zeros((h, N, d))
        self.F = np.zeros((h, N, 2 * d))  # free response of the error state, steps 1..h
        self.tau = np.zeros(N)
        self._ed = np.zeros((2 + 2 * h, Nd))  # [e0; delta_0 .. delta_{h-1}] per axis
        # views of the per-step buffers, made once (a view costs ~0.3 us; ~20 per step)
        R, F, ed = self.R, self.F, self._ed
        dl = ed[2:].reshape(h, 2, N, d)
        e0 = ed[:2].reshape(2, N, d)
        self._v = dict(
            Rp=R[:, :, :d], Rv=R[:, :, d:], Rp0=R[:-1, :, :d], Rv0=R[:-1, :, d:],
            Rp1=R[1:, :, :d], Rv1=R[1:, :, d:], R1=R[1:], rp_now=R[0, :, :d], rv_now=R[0, :, d:],
            dl0=dl[:, 0], dl1=dl[:, 1], e00=e0[0], e01=e0[1], Fv=F[:, :, d:],
            F4=F.reshape(h, N, 2, d))  # (+ q_u, the inputs' part of q, in _cost)

    def si(self, j: Any, i: Any) -> Any:
        return self.nu + self.n_m + (j - 1) * self.N + i

    def mi(self, m: Any) -> Any:
        return self.nu + m

    def _cost(self) -> None:
        h, Nd = self.h, self.N * self.d
        Q = [np.diag([self.wp, self.wv])] * h
        if self.P_term is not None:
            Q[-1] = self.P_term
        H = np.zeros((h, h))
        self._grad = np.zeros((h, 2 * h))  # q_t = 2 sum_j G_jt' Q_j F_j
        for j in range(h):
            Gj = self.G[j].T  # (2, h)
            H += Gj.T @ Q[j] @ Gj
            self._grad[:, 2 * j: 2 * j + 2] = 2.0 * Gj.T @ Q[j]
        H = 2.0 * (H + self.wu * np.eye(h))
        Pm = sp.kron(sp.csc_matrix(H), sp.eye(Nd), format="csc")
        blocks = [Pm]
        if self.n_m:
            blocks.append(sp.csc_matrix((self.n_m, self.n_m)))  # mu: no cost
        if self.n_s:
            blocks.append(2.0 * sp.eye(self.n_s))
        self.P = sp.triu(sp.block_diag(blocks, format="csc"), format="csc")
        self.q = np.zeros(self.nz)
        self.q[self.nu + self.n_m:] = self.params.slack_weight
        self._v["q_u"] = self.q[: self.nu].reshape(h, Nd)

    def set_reference(self, r_p: np.ndarray, r_v: np.ndarray, a: np.ndarray | None
                      ) -> np.ndarray:
        A, v = self.a, self._v
        v["Rp"][...] = r_p
        v["Rv"][...] = r_v
        if a is None:
            A[:] = 0.0
        else:
            A[:] = a
        # delta_t (2, Nd) per step into the stacked [e0; delta] buffer
        np.subtract(v["Rp0"] + self.a01 * v["Rv0"] + self.b0 * A, v["Rp1"], out=v["dl0"])
        np.subtract(self.a11 * v["Rv0"] + self.b1 * A, v["Rv1"], out=v["dl1"])
        umax = self.model.max_input
        np.subtract(-umax, A, out=self.l_ub)
        np.subtract(umax, A, out=self.u_ub)
        return self.q

    def set_state(self, p: np.ndarray, v: np.ndarray, vb: np.ndarray | None = None,
                  tau: np.ndarray | None = None) -> None:
        d, h, N = self.d, self.h, self.N
        w = self._v
        np.subtract(p, w["rp_now"], out=w["e00"])
        np.subtract(v, w["rv_now"], out=w["e01"])
        Ff = self.Phi @ self._ed  # (2h, Nd)
        # F (h, N, 2d) <- Ff rows (j, p / v): one strided copy
        w["F4"][...] = Ff.reshape(h, 2, N, d).transpose(0, 2, 1, 3)
        q = self.q
        np.matmul(self._grad, Ff, out=w["q_u"])
        if not self.params.feedforward and np.any(self.a):
            q[: self.nu] += 2.0 * self.wu * self.a.ravel()
        vb = self.velocity_bounds(v) if vb is None else vb
        off = w["Rv1"] + w["Fv"]
        np.subtract(vb, off, out=self.u_vb)
        np.subtract(-vb, off, out=self.l_vb)
        self.tau = self.braking.lookahead(vb[h - 1].max(axis=1)) if tau is None else tau

    def _coefficient_tables(self) -> None:
        """Constant parts of the row coefficients: g_p per entry, and the pieces of the
        tau-dependent terminal coefficients (value = base + slope tau[agent])."""
        h = self.h
        gp, gv = self.G[:, :, 0], self.G[h - 1, :, 1]
        gph = self.G[h - 1, :, 0]
        self._on_coef = gp.ravel()[self._on_g] if self.K else None
        self._pn_coef = (gp.ravel()[self._pn_g] * self._pn_s) if self.M else None
        if self.n_q:
            tq = self._oq_c % h
            self._oq_base, self._oq_slope = gph[tq], gv[tq]
            self._b0_h1 = float(self._oq_base[0])  # h = 1: the point rows' coefficient b0
            self._oq_agent = self._oq_c // h
        if self.n_t:
            sign = self.t_sign[self._pt_k]
            self._pt_base = sign * gph[self._pt_t]
            self._pt_slope = sign * self.t_look[self._pt_k] * gv[self._pt_t]

    def set_rows(self, lin: Linearisation) -> None:
        self._lin = lin
        d, h, K, M = self.d, self.h, self.K, self.M
        if not hasattr(self, "_on_coef"):
            self._coefficient_tables()
        X = self._v["R1"] + self.F  # the plan at W = 0: states the rows are shifted by
        xp = X[:, :, :d]
        coo = self.coo
        tau = lin.tau
        if K:
            n, b, act = lin.obstacle_normal, lin.obstacle_offset, lin.obstacle_active
            nf = n.reshape(-1)
            np.multiply(nf[self._on_n], self._on_coef, out=coo[self.v_on])
            inact = ~act
            np.subtract(b, einsum("jikd,jid->jik", n, xp), out=self.l_o)
            np.copyto(self.l_o, -INF, where=inact)
            if self.n_q:
                cq = self._oq_base + self._oq_slope * tau[self._oq_agent]
                np.multiply(nf[self._oq_n], cq, out=coo[self.v_oq])
                xq = xp[h - 1] + tau[:, None] * X[h - 1, :, d:]
                np.subtract(b[h - 1], einsum("ikd,id->ik", n[h - 1], xq), out=self.l_q)
                np.copyto(self.l_q, -INF, where=inact[h - 1])
                if h == 1 and not self.n_s:
                    self._drop_implied_rows(tau, cq)
        if M:
            n, act = lin.pair_normal, lin.pair_active
            hp = self.hp
            nf = n.reshape(-1)
            self._nf_pair, self._tau = nf, tau
            if hp:  # (h = 1 with the terminal rows: no pair point rows)
                I, J = self.pairs.I[:M], self.pairs.J[:M]
                np.multiply(nf[self._pn_n], self._pn_coef, out=coo[self.v_pn])
                rd = xp[:hp, I] - xp[:hp, J]
                np.copyto(self.l_p, self.c_pair - einsum("jmd,jmd->jm", n[:hp], rd))
                np.copyto(self.l_p, -INF, where=~act[:hp])
            if self.n_t:
                self._terminal_pairs(lin, xp[h - 1], X[h - 1, :, d:])

    def _drop_implied_rows(self, tau: np.ndarray, cq: np.ndarray | None = None) -> None:
        """Hard QP, h = 1: slot s's point row b0 n'W >= l_o and look-ahead row
        (b0 + tau b1) n'W >= l_q have the same normal on the one input W_0, so the one with
        the larger l / coefficient implies the other, which gets l = -inf (the same feasible
        set; not in the L1 QP, where the shared slack makes the rows non-parallel). Why: two
        parallel active rows make the KKT system singular (OSQP's polishing and
        :meth:`refine` fail on it and ADMM stalls)."""
        lo, lq = self.l_o[0], self.l_q
        if cq is None:  # (set_rows passes the look-ahead coefficients it wrote)
            cq = self._oq_base + self._oq_slope * tau[self._oq_agent]
        cq = cq.reshape(self.N, self.K, -1)
        q_first = lq / cq[:, :, 0] > lo / self._b0_h1
        np.copyto(lo, -INF, where=q_first)
        np.copyto(lq, -INF, where=~q_first)

    def _terminal_pairs(self, lin: Linearisation, xp: np.ndarray, xv: np.ndarray) -> None:
        """:meth:`MpcProblem._terminal_pairs` with the same numbers and fewer calls: the
        entries from the coefficient tables, sign_k a_k tau as one product (sign and switch
        are 0, +-1, so the products are exact and the bits those of the base method)."""
        M, h = self.M, self.h
        nh, act = lin.pair_normal[h - 1], lin.pair_active[h - 1]
        ct = self._pt_base + self._pt_slope * self._tau[self._pt_agent]
        np.multiply(self._nf_pair[self._pt_n], ct, out=self.coo[self.v_pt])
        D = self.pair_diff
        if D is not None:
            rd = D @ xp
        else:
            rd = xp[self.pairs.I[:M]] - xp[self.pairs.J[:M]]
        half = 0.5 * einsum("md,md->m", nh, rd)
        nv = einsum("kmd,md->km", xv[self.t_agent], nh)
        lt = 0.5 * self.c_pair - half - (self.t_signlook4 * lin.tau[self.t_agent]) * nv
        np.copyto(self.l_t, np.where(act, lt, -INF))

    def _write_terminal_pair_values(self, nh: np.ndarray, ta: np.ndarray) -> None:
        ct = self._pt_base + self._pt_slope * self._tau[self._pt_agent]
        np.multiply(self._nf_pair[self._pt_n], ct, out=self.coo[self.v_pt])

    def split(self, z: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, N, d = self.h, self.N, self.d
        W = z[: self.nu].reshape(h, N * d)
        # E (h, 2, N, d) -> (h, N, 2d): the same element-wise sums as per half, in two calls
        E = (self.Gfull @ W).reshape(h, 2, N, d).transpose(0, 2, 1, 3).reshape(h, N, 2 * d)
        X = np.empty((h + 1, N, 2 * d))
        X[0] = x0
        np.add(E, self.F, out=X[1:])
        X[1:] += self._v["R1"]
        U = W.reshape(h, N, d) + self.a
        return X, U, z[self.nu + self.n_m:]

    def encode(self, X: np.ndarray, U: np.ndarray, lin: Linearisation | None = None
               ) -> np.ndarray:
        z = np.zeros(self.nz)
        z[: self.nu] = (U - self.a).ravel()
        self._encode_mu(z, X, lin)
        return z

    def _mu_shift(self) -> np.ndarray:
        return self.R[self.h, :, : self.d] + self.F[self.h - 1, :, : self.d]

    def shift_duals(self, y: np.ndarray, old: Linearisation, new: Linearisation) -> np.ndarray:
        h, Nd = self.h, self.N * self.d
        out = np.zeros(self.m)
        for a in (0, self.row_v):
            _shift_rows(y[a: a + h * Nd].reshape(h, Nd), out[a: a + h * Nd].reshape(h, Nd))
        self._shift_safety_duals(y, old, new, out)
        return out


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


class ReferenceWindow:
    """The reference over steps k..k+h as arrays r_p, r_v (h+1, N, d), a (h, N, d), rolled
    forward by one step per control step (one new preview sample per step; rebuilt after a
    jump). Step k itself is the observation's reference."""

    def __init__(self, refs: ReferencePreview, h: int):
        self.refs, self.h = refs, h
        self.k = -10
        self.r_p = self.r_v = self.a = np.zeros(0)

    def at(self, k: int, now: RefSample) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h, scale = self.h, self.refs.scale
        if k == self.k + 1:
            if h > 1:  # (row 0 is the observation's below: only rows 1..h-1 move)
                self.r_p[1:-1] = self.r_p[2:]
                self.r_v[1:-1] = self.r_v[2:]
                self.a[1:-1] = self.a[2:]
            last = self.refs.get(k + h)
            self.r_p[-1] = last.positions
            self.r_v[-1] = last.velocities
            if scale != 1.0:
                self.r_v[-1] *= scale
            if h > 1:
                self.a[-1] = self.refs.get(k + h - 1).accelerations
        else:
            self.r_p, self.r_v, self.a = self.refs.window(k, h, now)
        self.k = k
        self.r_p[0] = now.positions
        self.r_v[0] = now.velocities * scale if scale != 1.0 else now.velocities
        self.a[0] = now.accelerations
        return self.r_p, self.r_v, self.a


class MpcController(Controller):
    """Sparse tangent-plane MPC with a braking terminal set (see the module docstring)."""

    name = "mpc"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = MpcParams

    def validate_params(self) -> None:
        p = self.params
        p.validate()
        if p.formulation not in FORMULATIONS:
            raise ParamError("formulation", f"must be one of {FORMULATIONS}, got "
                                            f"{p.formulation!r}")
        check_positive(p, "obstacle_range", "pair_range", "slack_weight", "eps", "rho")
        check_positive(p, "slack_tolerance", "coarse_eps", allow_zero=True)
        check_integer(p, 0, "max_obstacles_per_agent", "relinearize", "scaling",
                      "all_pairs_max_agents")
        check_integer(p, 1, "max_iter", "max_iter_alone", "check_termination")

    # ------------------------------------------------------------------ set-up
    def problem_class(self) -> type[MpcProblem]:
        """The QP form: ``condensed`` for short horizons (``auto``), else ``sparse``."""
        f = self.params.formulation
        if f == "condensed" or (f == "auto" and self.params.horizon <= CONDENSED_MAX_HORIZON):
            return CondensedMpcProblem
        return MpcProblem

    def _layouts(self, pairs: PairPattern) -> None:
        cls = self.problem_class()
        self.hard = cls(self.model, self.params, self.table, pairs, soft=False)
        self.soft = cls(self.model, self.params, self.table, pairs, soft=True)
        self.qp_hard: OsqpQp | None = None
        self.qp_soft: OsqpQp | None = None
        self.layout = self.hard

    def reset(self, setup: ControlSetup) -> None:
        model = setup.model
        if model.dynamics not in self.dynamics:
            raise ParamError("dynamics", f"mpc drives double integrators, not {model.dynamics}")
        (a00, _), (a10, a11) = model.A_axis
        if a00 != 1.0 or a10 != 0.0 or not 0.0 < a11 <= 1.0:
            raise ParamError("dynamics", "the braking terminal set needs p+ = p + a01 v + b0 u, "
                             "v+ = a11 v + b1 u with 0 < a11 <= 1")
        self.model = model
        self.dt = model.dt
        self.braking = Braking(model.A_axis, model.B_axis, model.max_input)
        p = self.params
        self.refs = ReferencePreview(setup.preview, 1.0)
        self.window = ReferenceWindow(self.refs, p.horizon)
        self.table = ObstacleTable.build(setup.obstacles if p.obstacles else (),
                                         model.dim, model.radius, p.backoff)
        self._obstacles_ref: Any = setup.obstacles
        # exact signed-distance kernels (1-Lipschitz, supporting tangent planes): the plan
        # check's shortcut relies on both (:meth:`_rows_imply_clear`)
        batch = self.table.batch
        self._exact_kinds = batch is None or "other" not in batch.kinds
        cap = p.max_iter if (p.backup_solver and BACKUP_AVAILABLE) else p.max_iter_alone
        self.settings = osqp_settings(eps_abs=p.eps, eps_rel=p.eps, max_iter=cap,
                                      rho=p.rho, adaptive_rho=p.adaptive_rho,
                                      adaptive_rho_tolerance=p.adaptive_rho_tolerance,
                                      scaling=p.scaling, check_termination=p.check_termination)
        self.plan: tuple[np.ndarray, np.ndarray] | None = None  # (X, U) of the last step
        self.plan_step = -10
        self.lin: Linearisation | None = None
        self._duals: tuple[np.ndarray, Linearisation] | None = None
        self.rebuilds = 0
        self._exact = False  # the last trusted hard answer was an exact KKT point
        self._wait = self._backoff = 0  # steps until the active-set guess is tried again
        self.active_set_hits = self.active_set_tries = 0
        self.plan_rechecks = 0  # extra passes because the plan met an obstacle without a row
        self.layout: MpcProblem | None = None
        self._pairs_full = not (p.agent_barriers and model.n_agents > p.all_pairs_max_agents)
        if self._pairs_full:
            self._layouts(PairPattern(model.n_agents))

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

    # ------------------------------------------------------------------ candidate
    def _brake(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One proportional braking step from states x (N, 2d): (x+ (N, 2d), u (N, d))."""
        d = self.model.dim
        v = x[:, d:]
        u, c1, c2 = self.braking.brake(v)
        out = np.empty_like(x)
        out[:, :d] = x[:, :d] + c1[:, None] * v
        out[:, d:] = c2[:, None] * v
        return out, u

    def candidate(self, k: int, p: np.ndarray, v: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, bool]:
        """(X (h, N, 2d) states at steps k+1..k+h, U (h, N, d), shifted): the previous plan
        shifted by one step plus one braking step (shifted = True), or the braking trajectory
        from x(k). It meets every row of this step's QP when the previous plan was exact."""
        h, N, d = self.params.horizon, self.model.n_agents, self.model.dim
        X = np.empty((h, N, 2 * d))
        if h == 1:  # one braking step written in place (the same expressions as _brake)
            u, c1, c2 = self.braking.brake(v)
            np.add(p, c1[:, None] * v, out=X[0, :, :d])
            np.multiply(c2[:, None], v, out=X[0, :, d:])
            return X, u[None], False  # (u: a fresh (N, d) from brake)
        U = np.empty((h, N, d))
        if self.plan is not None and self.plan_step == k - 1 and h > 1:
            Xp, Up = self.plan
            X[: h - 1] = Xp[2:]
            U[: h - 1] = Up[1:]
            X[h - 1], U[h - 1] = self._brake(Xp[h])
            return X, U, True
        x = np.concatenate([p, v], axis=1)
        for j in range(h):
            x, U[j] = self._brake(x)
            X[j] = x
        return X, U, False

    def linearise(self, X: np.ndarray, tau: np.ndarray) -> Linearisation:
        """The safety rows at the plan X (h, N, 2d) (states at steps 1..h).

        Steps 1..h: the tangent plane at each position. Step h (terminal look-ahead): the
        plane must hold at both ends of S = [p_h, p_h + tau v_h]. The tangent plane at p_h is
        kept when it also holds at the far end (the plan's S then meets it, which is all the
        recursive-feasibility argument needs); otherwise the plane through the point of S
        nearest to the obstacle is used (it separates all of S when S is clear). Pairs
        likewise: the normal unit(p_I - p_J) is kept when the four vertices of S_I - S_J meet
        it, else the normal through the closest points of the two segments.
        """
        prm, lay = self.params, self.hard
        h, N, d, K, M = prm.horizon, self.model.n_agents, self.model.dim, lay.K, lay.M
        T = lay.T
        P = X[:, :, :d]
        dq = tau[:, None] * X[h - 1, :, d:]  # (N, d): q_h - p_h
        if K:
            rng = prm.obstacle_range
            table = self.table
            pts = P.reshape(h * N, d)
            if table.moving:
                H, Nn, B = self._moving_planes(P, P[h - 1] + dq, T)
            else:
                H, Nn = table.halfspaces(pts)  # (h N, L), (h N, L, d)
                B = einsum("mld,md->ml", Nn, pts) - H
                if T:
                    Ht = H[(h - 1) * N:]
                    hq = Ht + einsum("nld,nd->nl", Nn[(h - 1) * N:], dq)
                    below = hq < 0.0  # (mostly none: then no segment query, one call less)
                    if _any(below, axis=None) and _any(need := below & (Ht >= 0.0), axis=None):
                        hs, ns, sp_ = table.segment_halfspaces(P[h - 1], P[h - 1] + dq)
                        bs = einsum("nld,nld->nl", ns, sp_) - hs
                        Ht[need] = hs[need]
                        Nn[(h - 1) * N:][need] = ns[need]
                        B[(h - 1) * N:][need] = bs[need]
            slots = select_slots(H, K)
            if slots is None:
                slot_idx = lay.slot_all
            else:
                H, Nn, B = gather_slots(slots, H, Nn, B)
                slot_idx = slots
            active = H <= rng
            obs = dict(obstacle_normal=Nn.reshape(h, N, K, d), obstacle_offset=B.reshape(h, N, K),
                       obstacle_active=active.reshape(h, N, K),
                       obstacle_slot=np.where(active, slot_idx, -1).reshape(h, N, K),
                       identity_slots=slots is None)
        else:
            obs = dict(obstacle_normal=None, obstacle_offset=None, obstacle_active=None,
                       obstacle_slot=None)
        pn = pa = None
        if M:
            pairs = self.layout.pairs
            I, J = pairs.I[:M], pairs.J[:M]
            D = self.hard.pair_diff
            diff = D @ P if D is not None else P[:, I] - P[:, J]  # (h, M, d)
            n, dist = unit_pairs(diff.reshape(h * M, d))
            n = n.reshape(h, M, d)
            dist = dist.reshape(h, M)
            if T:
                nh, dh = n[h - 1], dist[h - 1]
                wi, wj = einsum("kmd,md->km", dq[lay.pair_ij], nh)
                # the smallest n . x over the vertices of S_I - S_J
                low = dh + np.minimum(wi, 0.0) - np.maximum(wj, 0.0)
                c = lay.c_pair
                below = low < c
                if _any(below) and _any(need := below & (dh >= c)):
                    a0, b0 = P[h - 1, I], P[h - 1, J]
                    s_, t_ = segment_closest(a0, a0 + dq[I], b0, b0 + dq[J])
                    ds = (a0 + s_[:, None] * dq[I]) - (b0 + t_[:, None] * dq[J])
                    ns, dss = unit_pairs(ds)
                    nh[need] = ns[need]
                    dh[need] = dss[need]
            pn = n
            pa = dist - lay.c_pair <= prm.pair_range
        return Linearisation(pair_normal=pn, pair_active=pa, p_bar=P, tau=tau, **obs)

    def _plan_clear(self, X: np.ndarray, lin: Linearisation, tau: np.ndarray,
                    violation: float | None = None) -> bool:
        """Whether the plan X (h, N, 2d) clears every inflated obstacle and pair at its
        positions and terminal look-ahead points, also those that had no active row (beyond
        range or slots where it was linearised; the rows guarantee the rest). A plan that
        fails is re-linearised once, so the next candidate is feasible. violation: the
        recomputed worst row violation of the answer X came from (:meth:`_rows_imply_clear`
        may then answer without the queries)."""
        if violation is not None and self._rows_imply_clear(X, lin, tau, violation):
            return True
        lay = self.hard
        h, N, d, M = self.params.horizon, self.model.n_agents, self.model.dim, lay.M
        P = X[:, :, :d]
        tol = -1e-6
        if lay.K and lin.obstacle_active is not None and not lin.obstacle_active.all():
            pts = np.concatenate([P.reshape(h * N, d), P[h - 1] + tau[:, None] * X[h - 1, :, d:]])
            if self.table.moving:
                return True  # the braking argument does not cover moving obstacles anyway
            H = self.table.barrier_values(pts)  # (the values only: no normals needed)
            if H.min() < tol:
                return False
        if M and lin.pair_active is not None and not lin.pair_active.all():
            I, J = lay.pairs.I[:M], lay.pairs.J[:M]
            D = lay.pair_diff
            diff = D @ P if D is not None else P[:, I] - P[:, J]  # (h, M, d)
            if np.sqrt(einsum("jmd,jmd->jm", diff, diff)).min() - lay.c_pair < tol:
                return False
        return True

    def _rows_imply_clear(self, X: np.ndarray, lin: Linearisation, tau: np.ndarray,
                          violation: float) -> bool:
        """True only when :meth:`_plan_clear` is sure to answer True for the plan X of an
        (almost) exact answer, so its queries can be skipped (False: run them).

        Obstacles (slot k = obstacle k, static): an active row (n, b) is a supporting plane
        of the convex barrier, H(x) >= n'x - b, and the row value *is* n'x - b [units] at the
        plan point or look-ahead point, so H >= -violation there (h = 1 with an implied row
        dropped: >= -violation (b0 + tau b1) / b0, the parallel rows' coefficient ratio). An
        inactive row has H(p_bar) > obstacle_range at its linearisation point (also at step
        h, where the segment value is at most the point value), and H is 1-Lipschitz, so
        H >= obstacle_range - |x - p_bar| at the plan's point x. Pairs likewise: the active
        pair and terminal rows give |p_I - p_J| >= c - 2 violation, an inactive pair has
        |p_I - p_J| - c > pair_range - |dp_I| - |dp_J|. With every displacement |x - p_bar|
        (points of steps 1..h and look-ahead points against p_bar of step h) below
        obstacle_range and pair_range / 2, and the violation bound below 1e-7 (the check's
        tolerance is 1e-6), every value the check computes is >= its tolerance. Only for
        balls, boxes and cylinders (exact signed distances; other shapes' planes come from
        their own ``halfspace``) and with the terminal look-ahead rows.
        """
        lay, prm = self.hard, self.params
        if lay.K and not (lin.identity_slots and lay.n_q and self._exact_kinds):
            return False  # (no look-ahead rows: the check's look-ahead points have none)
        if self.table.moving:
            return False
        h, d = prm.horizon, self.model.dim
        ratio = 1.0 + float(_amax(tau, initial=0.0)) * lay.b1 / lay.b0 if h == 1 else 1.0
        if not violation * ratio <= 1e-7:
            return False
        dx = np.empty((h + 1,) + lin.p_bar.shape[1:])
        np.subtract(X[:, :, :d], lin.p_bar, out=dx[:h])
        np.multiply(tau[:, None], X[h - 1, :, d:], out=dx[h])
        dx[h] += dx[h - 1]  # q_h - p_bar_h = (p_h - p_bar_h) + tau v_h
        reach = float(_amax(np.abs(dx, out=dx), axis=None)) * math.sqrt(d)  # >= |x - p_bar|
        limit = min(prm.obstacle_range if lay.K else INF, 0.5 * prm.pair_range if lay.M
                    else INF)
        return bool(reach < limit)

    def _moving_planes(self, P: np.ndarray, q_h: np.ndarray, T: bool
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(H, n, b) (h N, L(, d)) with each obstacle moved to its place at step j (c + j dt
        v_o): the queries run on the points minus that shift; b gains n . shift."""
        h, N, d = P.shape
        table = self.table
        L = table.count
        H = np.empty((h, N, L))
        Nn = np.empty((h, N, L, d))
        B = np.empty((h, N, L))
        for j in range(h):
            shift = (j + 1) * self.dt * table.velocities  # (L, d)
            if T and j == h - 1:
                batch = table.batch
                saved = batch.centers.copy()
                batch.centers += shift
                batch.refresh_groups()
                try:
                    hs, ns, s = table.segment_halfspaces(P[j], q_h)
                finally:
                    batch.centers[:] = saved
                    batch.refresh_groups()
                H[j], Nn[j] = hs, ns
                B[j] = einsum("mld,mld->ml", ns, s) - hs
            else:
                rel = P[j][:, None, :] - shift[None]
                H[j], Nn[j] = table.halfspaces(rel)
                B[j] = einsum("mld,mld->ml", Nn[j], rel) - H[j] + einsum(
                    "mld,ld->ml", Nn[j], shift)
        return H.reshape(h * N, L), Nn.reshape(h * N, L, d), B.reshape(h * N, L)

    # ------------------------------------------------------------------ step
    def _solve(self, qp: OsqpQp | None, lay: MpcProblem, q: np.ndarray,
               x0: np.ndarray | None, y0: np.ndarray | None = None) -> tuple[OsqpQp, Any]:
        if qp is None:
            A = lay.A.copy()
            A.data = lay.Ax()
            ce = self.params.coarse_eps
            qp = OsqpQp(lay.P, q, A, lay.l, lay.u, self.settings,
                        coarse_eps=ce if ce > 0 else None, backup=self.params.backup_solver,
                        static_scaling=self.params.static_scaling,
                        refine=lay.refine if lay is self.hard else None)
        else:
            qp.update(q=q, l=lay.l, u=lay.u, Ax=lay.Ax())
        return qp, qp.solve(x0, y0)

    def _fill(self, lay: MpcProblem, k: int, obs: Observation, p: np.ndarray, v: np.ndarray,
              vb: np.ndarray, lin: Linearisation) -> np.ndarray:
        r_p, r_v, a = self.window.at(k, obs.reference)
        q = lay.set_reference(r_p, r_v, a)
        lay.set_state(p, v, vb, lin.tau)
        lay.set_rows(lin)
        return q

    def __call__(self, obs: Observation) -> Command:
        p = np.asarray(obs.positions, float)
        v = np.asarray(obs.velocities, float)
        k = obs.step
        if obs.obstacles is not self._obstacles_ref and self.params.obstacles:
            self.table.refresh(obs.obstacles)
            self._obstacles_ref = obs.obstacles
        if not self._pairs_full:  # (all pairs: the layout never changes)
            self._ensure_layout(p)
        hard = self.hard
        Xc, Uc, shifted = self.candidate(k, p, v)
        vb = hard.velocity_bounds(v)
        tau = self.braking.lookahead(_amax(vb[-1], axis=1))
        lin = lin_c = self.linearise(Xc, tau)
        iters, solve_time, statuses = 0, 0.0, []
        y0 = None
        if shifted and self._duals is not None and self.params.dual_warm_start:
            y0 = hard.shift_duals(self._duals[0], self._duals[1], lin)
        yg = None  # the active-set guess: the previous exact multipliers, shifted
        if self._exact and self._duals is not None and self.params.active_set and (
                shifted or (self.params.horizon == 1 and self.plan_step == k - 1)):
            # (h = 1: no plan to shift, the rows of consecutive steps correspond anyway; with
            # slot k = obstacle k row for row)
            if y0 is not None:
                yg = y0
            elif self._duals[1].identity_slots and lin.identity_slots and not shifted:
                yg = self._duals[0]
            else:
                yg = hard.shift_duals(self._duals[0], self._duals[1], lin)
        sol = None
        x_now = np.concatenate([p, v], axis=1)
        passes, it, checked = 1 + self.params.relinearize, 0, False
        while True:  # hard QP (the rho = inf exact penalty)
            q = self._fill(hard, k, obs, p, v, vb, lin)
            t0 = time.perf_counter()
            sol = None
            if it == 0 and yg is not None:
                sol = self._active_set_solve(hard, q, yg)
            if sol is None:
                x0 = hard.encode(Xc, Uc, lin_c) if it == 0 else None  # after the fill: new R
                # OSQP's own warm start is stale after active-set steps: the guess's multipliers
                self.qp_hard, sol = self._solve(self.qp_hard, hard, q, x0,
                                                y0 if y0 is not None or it else yg)
            solve_time += time.perf_counter() - t0
            iters += sol.iterations
            statuses.append(sol.status)
            it += 1
            if not sol.trusted:
                break
            X, _U, _S = hard.split(sol.x, x_now)
            if it >= passes:
                if checked or self._plan_clear(X[1:], lin, tau,
                                               sol.violation if sol.polished else None):
                    break
                checked = True  # the plan meets an obstacle / pair without a row: once more
                self.plan_rechecks += 1
            lin, y0 = self.linearise(X[1:], tau), None
        assert sol is not None
        self.lin = lin
        self._duals = None
        self._exact = sol.trusted and sol.polished
        if sol.trusted:
            self._duals = (sol.y, lin)
            return self._command(k, hard, sol.x, x_now, iters, solve_time, statuses,
                                 sol.violation, split=(X, _U, _S))
        if lin is not lin_c:  # relinearised: the candidate is certified by its own rows
            self._fill(hard, k, obs, p, v, vb, lin_c)
        zc = hard.encode(Xc, Uc, lin_c)
        candidate_ok = bool(hard.row_violations(zc).max(initial=0.0) <= 1e-4)
        if candidate_ok and not sol.infeasible:
            # the hard QP stalled (iteration cap) but is feasible: its candidate answers
            return self._candidate_fallback(k, Xc, Uc, x_now, iters, solve_time, statuses)
        soft_sol = None
        if self.soft.n_s:  # the L1 exact-penalty QP: always feasible
            q = self._fill(self.soft, k, obs, p, v, vb, lin)
            t0 = time.perf_counter()
            self.qp_soft, soft_sol = self._solve(self.qp_soft, self.soft, q, None)
            solve_time += time.perf_counter() - t0
            iters += soft_sol.iterations
            statuses.append(soft_sol.status)
            if soft_sol.trusted:
                slack = float(np.max(soft_sol.x[self.soft.nx + self.soft.nu:], initial=0.0))
                if slack <= self.params.slack_tolerance:
                    return self._command(k, self.soft, soft_sol.x, x_now, iters, solve_time,
                                         statuses, soft_sol.violation)
        # the candidate meets every row (recursive feasibility) unless disturbed: use it
        if candidate_ok:
            return self._candidate_fallback(k, Xc, Uc, x_now, iters, solve_time, statuses)
        if soft_sol is not None and soft_sol.trusted:
            return self._command(k, self.soft, soft_sol.x, x_now, iters, solve_time, statuses,
                                 soft_sol.violation)
        return self._fallback(k, p, v, iters, solve_time, statuses)

    def _active_set_solve(self, lay: MpcProblem, q: np.ndarray, y0: np.ndarray
                          ) -> QpSolution | None:
        """The hard QP's exact minimiser from the previous step's active set, or None (then
        OSQP solves it). The guess: the rows whose shifted multipliers y0 (from an exact
        answer: polished, refined or this) are non-zero; :meth:`MpcProblem.refine` repairs
        it (drop the worst wrong-signed row, add the violated ones) and checks the KKT point
        in the full space; kept only with the recomputed violation of every row <= 1e-6 (the
        rule for a polished OSQP answer). After a miss the next tries wait 1, 2, 4, .. 16
        steps (a deadlock changes the active set every step)."""
        self._wait -= 1
        if self._wait > 0:
            return None
        self.active_set_tries += 1
        exact = lay.refine(None, None, q, lay.l, lay.u, guess=y0)
        sol = None
        if exact is not None:
            violation = exact[3]
            if violation <= 1e-6:
                sol = QpSolution(x=exact[0], y=exact[1], status="solved (active set)",
                                 status_val=0, iterations=0, solve_time=0.0, trusted=True,
                                 violation=violation, infeasible=False, polished=True)
                self.active_set_hits += 1
        self._backoff = 0 if sol is not None else min(max(2 * self._backoff, 1), 16)
        self._wait = self._backoff + 1 if self._backoff else 0
        return sol

    def _command(self, k: int, lay: MpcProblem, z: np.ndarray, x_now: np.ndarray, iters: int,
                 solve_time: float, statuses: list[str], violation: float,
                 split: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Command:
        """The first input of a trusted plan z; violation: the wrapper's recomputed worst
        violation of the QP's rows by z (the trust rule needs it); split: z already split."""
        X, U, slacks = lay.split(z, x_now) if split is None else split
        self.layout = lay
        self.plan = (X, U)
        self.plan_step = k
        slack = float(_amax(slacks, initial=0.0)) if slacks.size else 0.0
        umax = self.model.max_input
        u = np.maximum(U[0], -umax)
        np.minimum(u, umax, out=u)
        relaxed = slack > self.params.slack_tolerance
        msg = "hard QP" if lay is self.hard else f"L1 QP after {statuses[0]}; slack {slack:.3g}"
        if statuses[-1].startswith("clarabel"):
            msg += " (interior-point backup after OSQP's iteration cap)"
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=RELAXED if relaxed else SOLVED, solver_status=statuses[-1],
            iterations=iters, solve_time=solve_time, slack=slack if relaxed else 0.0,
            violation=violation, message=msg))

    def _candidate_fallback(self, k: int, Xc: np.ndarray, Uc: np.ndarray, x_now: np.ndarray,
                            iters: int, solve_time: float, statuses: list[str]) -> Command:
        X = np.concatenate([x_now[None], Xc])
        self.plan = (X, Uc)
        self.plan_step = k
        return Command(u=Uc[0].copy(), kind=ACCELERATION, info=SolveInfo(
            status=FALLBACK, solver_status=statuses[-1] if statuses else "", iterations=iters,
            solve_time=solve_time, fallback=True, violation=0.0,
            message=f"candidate fallback (shifted plan + braking, meets every row) after: "
                    f"{', '.join(statuses)}"))

    def _fallback(self, k: int, p: np.ndarray, v: np.ndarray, iters: int, solve_time: float,
                  statuses: list[str]) -> Command:
        u, _, _ = self.braking.brake(v)
        self.plan = None
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=FALLBACK, solver_status=statuses[-1] if statuses else "", iterations=iters,
            solve_time=solve_time, fallback=True, violation=0.0,
            message=f"braking fallback after: {', '.join(statuses)}"))


def build_mpc_qp(model: AgentModel, positions: np.ndarray, velocities: np.ndarray,
                 references: list[RefSample], obstacles=(), params: MpcParams | None = None,
                 plan: np.ndarray | None = None) -> tuple[QpMatrices, MpcProblem, Linearisation]:
    """The default MPC's QP of one step without solving it: references[j] is the reference at
    step k + j (j = 0..h); plan (h, N, 2d): the states the rows are linearised at (default:
    the braking trajectory from x(k), the candidate of a first step)."""
    params = params or MpcParams()
    h = params.horizon
    ctrl = MpcController(params)
    ctrl.reset(ControlSetup(model=model, obstacles=tuple(obstacles),
                            preview=lambda k: references[min(k, h)], n_steps=h + 1, seed=0))
    p = np.asarray(positions, float)
    v = np.asarray(velocities, float)
    lay = ctrl.hard
    r_p = np.stack([s.positions for s in references[: h + 1]])
    r_v = np.stack([s.velocities for s in references[: h + 1]])
    a = np.stack([s.accelerations for s in references[:h]])
    q = lay.set_reference(r_p, r_v, a)
    lay.set_state(p, v)
    X = ctrl.candidate(0, p, v)[0] if plan is None else np.asarray(plan, float)
    lin = ctrl.linearise(X, lay.tau)
    lay.set_rows(lin)
    return lay.matrices(q), lay, lin
