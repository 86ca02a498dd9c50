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
  3. braking fallback u = clip(-(a10 p + a11 v) / b1)
     (:func:`~mjformation.qp.braking.braking_input`), ``fallback``.
rho_p = 100 and rho_o = 1000 are moderate on purpose: OSQP scales the cost by its largest
|q|, and a much larger linear weight turns the QP into an LP for ADMM.
A later stage whose input meets every stage-0 row anyway (stage 0 stopped at its iteration
cap, the slacks stayed at the solver residual) is reported ``solved``.
SolveInfo: slack = largest safety slack (0 when hard; the CLF slack is in ``message``),
violation = worst violation of the stage-0 (hard) rows by the returned [u, s] computed from
the matrices (the wrapper's trust check for stage 0, COO sums otherwise), not taken from the
solver. OSQP runs two-phase (``coarse_eps`` = 1e-3 then polish, else continue to ``eps`` =
1e-5), capped at ``max_iter`` with the interior-point backup for stalls
(:mod:`~mjformation.qp.osqp`).

Values: the stage-0 values take a fixed number of numpy calls whatever N is: the per-axis
CLF algebra on the stacked (2, N d) error with one (6, 2) matrix product, every obstacle of a
kind queried at once (:class:`~mjformation.geometry.queries.ObstacleSet`), the K nearest kept
by barrier value, pair differences by a signed incidence matrix for up to 24 agents, all
written through views of preallocated buffers (:class:`ClfCbfLayout`).

Active set first (``active_set``, :meth:`ClfCbfLayout.active_set_solve`): stage 0 is first
solved exactly from the previous step's active set (the KKT system of the few active rows with
the diagonal P, :mod:`~mjformation.qp.active_set`), trusted when primal and dual feasible with
the recomputed violation <= 1e-6 (OSQP's rule for a polished answer); OSQP (then warm-started
from that answer) runs only when the guess does not settle, and after a miss the guess waits
1, 2, 4, .. 16 steps. A pass never holds both rows R1 and R2 of one slot or pair: they are
parallel (the same normal on the same inputs), so holding both makes the KKT matrix singular;
of two such rows the one binding along the normal is kept (the other is then met, which the
next pass checks like any row). Measurements: docs/controllers-qp.md.

Modules: :mod:`.params`, :mod:`.layout` (the QP's rows and values, :func:`build_clf_cbf_qp`),
:mod:`.controller` (the ladder).
"""

from mjformation.controllers.clf_cbf.controller import ClfCbfController
from mjformation.controllers.clf_cbf.layout import (
    ClfCbfLayout,
    StepValues,
    build_clf_cbf_qp,
    pair_range,
)
from mjformation.controllers.clf_cbf.params import ClfCbfParams

__all__ = ["ClfCbfController", "ClfCbfLayout", "ClfCbfParams", "StepValues",
           "build_clf_cbf_qp", "pair_range"]
