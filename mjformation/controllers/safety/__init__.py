"""The CBF safety filter: wraps any controller, or a caller's command, so every command
keeps the agents off the obstacles, each other and (optionally) the arena's walls.

One QP per control step over all agents' commands u (N d,) [units/s^2 for double
integrators, units/s for single integrators]:

    minimise   |u - u_nom|^2            (P = 2 I, q = -2 u_nom: no CLF row, u_nom given)
    subject to box, speed polygon, obstacle / arena / pair barrier rows R1 [, R2].

Position map with the input held over the step (exact ZOH, per axis):
    double integrator  p_{k+1} = p + a01 v + b0 u,  p_{k+2} = p + f2v v + G2 u
                       (G2 = b0 + a01 b1 + b0, f2v = a01 + a01 a11; a00 = 1, a10 = 0);
    single integrator  p_{k+1} = p + dt u  (c1 = 0, G1 = dt; R2 would only be stricter).

Barriers h [units]: obstacle sd(p) - m_o - r - m_extra - backoff (exact signed distance of
every geometry, :class:`~mjformation.controllers.barriers.ObstacleTable`); pair
|p_i - p_j| - 2 r - m_a - backoff; arena wall p_a - lo_a - r - m_extra - backoff (and
hi_a - ...). Each is linearised with its unit normal n at the current position (a lower
bound for convex obstacles and for |p_i - p_j|, exact for walls). With
gamma = 1 - exp(-cbf_rate dt):

    R1:  h(p_{k+1}) >= (1 - gamma) h(p_k)      ->  G1 n'u >= -gamma h - c1 n'v (+ dt n'v_o)
    R2:  h(p_{k+2}) >= (1 - gamma) h(p_{k+1})  ->  (G2 - (1-gamma) G1) n'u >=
                                  -gamma h - (f2v - (1-gamma) c1) n'v (+ (1+gamma) dt n'v_o)

(pair rows act on u_i - u_j with n_ij; a moving obstacle's v_o enters as written). R1 at
every step gives h(p_k) >= (1 - gamma)^k h(p_0) >= 0 on the exact model. Rows enter only
within range: sensing_range, at least dt w / gamma (w = sqrt(d) v_max, plus the obstacle's
speed; twice for pairs) so R1 is feasible when a barrier appears; others get l = -inf.

Box: |u| <= u_max per component; ``speed_limit: box`` also |v_{k+1}| <= v_max per component,
clipped into the input box (an agent above the bound brakes at full input). ``speed_limit:
norm``: c_s' v_{k+1} <= v_max cos(pi / S) for S = ``speed_polygon_sides`` unit normals c_s in
the x-y plane (the inscribed polygon, so |v_{k+1}| <= v_max; Robotarium's octagon is S = 8),
each bound at least c_s' u_brake so the braking input always meets it; in 3-D z keeps the
per-component bound. Single integrators: v_{k+1} = u, bound min(max_input, max_velocity).

Solve: a nominal input that meets every row is returned unchanged (status ``passed``); else
the exact active-set solve from the previous step's multipliers (or the empty set, whose
passes add the violated rows; :class:`~mjformation.qp.active_set.ActiveSetQp`), accepted with
violation <= 1e-6; else OSQP on the hard QP (trusted by its recomputed violation); else the
relaxed QP (one slack sigma >= 0 per obstacle slot, arena wall and pair in its R1 and R2
rows, cost slack_weight sigma + sigma^2; status ``relaxed``, the largest sigma recorded); else
the braking input (:func:`~mjformation.qp.braking.braking_input`; zero velocity for single
integrators), status ``fallback``. Never NaN. Measurements and usage: docs/safety.md.

Modules: :mod:`.params`, :mod:`.layout` (rows and values), :mod:`.filter` (the solve).
"""

from mjformation.controllers.safety.filter import (
    PASSED,
    CbfSafetyFilter,
    SafetyFilteredController,
    SafetyInfo,
)
from mjformation.controllers.safety.layout import FilterLayout, FilterValues
from mjformation.controllers.safety.params import (
    FILTERS,
    SPEED_LIMITS,
    SafetyFilterParams,
    check_safety_params,
)

__all__ = ["FILTERS", "PASSED", "SPEED_LIMITS", "CbfSafetyFilter", "FilterLayout",
           "FilterValues", "SafetyFilterParams", "SafetyFilteredController", "SafetyInfo",
           "check_safety_params"]
