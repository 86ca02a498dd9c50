"""The braking law every QP controller (and the simulation loop) falls back to.

Model, per axis (exact ZOH): p+ = a00 p + a01 v + b0 u, v+ = a10 p + a11 v + b1 u, with
|u|_inf <= a = ``max_input`` [units/s^2]. The law is the **one-step stop**: the input that
makes the next velocity zero,

    u* = -(a10 p + a11 v) / b1                                  (d,) per agent [units/s^2],

saturated to the input bound. Two saturations are used, and that is the only difference:

* per component, u = clip(u*, -a, a) (:func:`braking_input`; the controllers' last
  fallback, and :func:`fallback_input` for the loop, which uses the undamped double integrator
  a10 = 0, a11 = 1, b1 = dt: u = clip(-v / dt, -a, a); a velocity-commanded agent stops with
  v = 0);
* along the velocity, u = -beta v, beta = min(a / |v|_inf, a11 / b1) (:class:`Braking`, for
  a00 = 1, a10 = 0): the same u* when |v|_inf <= w1 = a b1 / a11 (the agent stops in one
  step), else the whole vector scaled to |u|_inf = a. The velocity then only shrinks along
  its own direction, so the agent stays on the ray p + s v: the MPC's braking terminal set
  needs that (:meth:`Braking.lookahead`, docs/controllers-qp.md).

The two saturations give different inputs above w1, so both are kept (merging them would
change every run that falls back); they agree (up to rounding) below it.
"""

from __future__ import annotations

import numpy as np

from mjformation.core.types import VELOCITY, AgentModel


def one_step_stop(v: np.ndarray, b1: float, max_input: float, a11: float | None = None,
                  a10: float = 0.0, p: np.ndarray | None = None) -> np.ndarray:
    """clip(-(a10 p + a11 v) / b1, -a, a) for velocities v (and positions p) (..., d);
    ``a11=None``: the undamped form clip(-v / b1, -a, a) (no position term)."""
    num = v if a11 is None else a10 * p + a11 * v
    return np.clip(-num / b1, -max_input, max_input)


def braking_input(model: AgentModel, p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, d) [units/s^2]: the one-step stop of ``model`` for positions p and velocities v
    (N, d), clipped per component: u = clip(-(a10 p + a11 v) / b1, -u_max, u_max)."""
    (_, _), (a10, a11) = model.A_axis
    return one_step_stop(v, model.B_axis[1, 0], model.max_input, a11, a10, p)


def fallback_input(model: AgentModel, v: np.ndarray, kind: str) -> np.ndarray:
    """The simulation loop's braking command for velocities v (N, d) [units/s]: for
    ``kind`` velocity v = 0; for acceleration the undamped one-step stop
    a = clip(-v / dt, -u_max, u_max) [units/s^2] (dt = ``model.dt`` [s])."""
    if kind == VELOCITY:
        return np.zeros_like(v)
    return one_step_stop(v, model.dt, model.max_input)


class Braking:
    """Proportional braking along the velocity and its look-ahead, with the model's constants
    unpacked once (the MPC calls both every step). Needs a00 = 1, a10 = 0."""

    def __init__(self, A_axis: np.ndarray, B_axis: np.ndarray, max_input: float):
        (_, self.a01), (_, self.a11) = np.asarray(A_axis, float).tolist()
        self.b0, self.b1 = np.asarray(B_axis, float)[:, 0].tolist()
        self.a = float(max_input)
        self.w1 = self.a * self.b1 / self.a11  # fastest speed stopped in one step [units/s]
        self.beta_max = self.a11 / self.b1
        # lookahead's constant terms (the same float products, computed once)
        self._la_num = self.b0 * self.a
        self._la_den = (1.0 - self.a11, self.b1 * self.a)

    def brake(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u (..., d), c1 (...,), c2 (...,)) for velocities v (..., d): u = -beta v with
        beta = min(a / |v|_inf, a11 / b1) [1/s], and the factors of the next state
        p+ = p + c1 v, v+ = c2 v (c1 = a01 - b0 beta [s], c2 = a11 - b1 beta)."""
        w = np.maximum.reduce(np.abs(v), axis=-1)
        beta = np.minimum(self.a / np.maximum(w, 1e-300), self.beta_max)
        return -beta[..., None] * v, self.a01 - self.b0 * beta, self.a11 - self.b1 * beta

    def lookahead(self, speed_bound: np.ndarray) -> np.ndarray:
        """tau [s] (...,) with which {p, p + tau v} inside a convex set keeps every later
        position of the :meth:`brake` trajectory inside it, for |v|_inf <= V = speed_bound.

        One braking step maps the look-ahead point q = p + tau v to q+ = p + (c1 + tau c2) v,
        so the segments are nested, [p+, q+] in [p, q], iff c1 + tau c2 <= tau, i.e.
        tau >= c1 / (1 - c2) = (a01 w - b0 a) / ((1 - a11) w + b1 a) at speed w > w1 (full
        braking), and tau >= a01 - b0 a11 / b1 for w <= w1 (one-step stop). The bound is
        non-decreasing in w, so tau is that expression at w = max(V, w1). Double integrator:
        tau = max(V, a dt) / a - dt / 2.
        """
        w = np.maximum(speed_bound, self.w1)
        c, e = self._la_den
        num = self.a01 * w
        num -= self._la_num
        w *= c  # (w: a fresh array) the denominator in place
        w += e
        num /= w
        return num
