"""Nonlinear MPC with the exact obstacle constraints (CasADi + IPOPT): the reference that
measures what the tangent-plane approximation of :mod:`mpc` costs.

The same horizon, model, cost and bounds as :class:`~mjformation.controllers.mpc.MpcController`
(cost on positions, velocities and inputs, terminal option, |u| <= u_max and the velocity
bound vbar_j as variable bounds), but the obstacle and pair rows are the nonlinear
conditions themselves, for every agent i, obstacle o and step j = 1..h:

    sphere / disc / point / 2-D cylinder:  |p - c_j|^2 >= (R + rho_o)^2
    box (2-D or 3-D, rotated):            sum_k max(|q_k| - h_k, 0)^2 >= rho_o^2,
                                           q = R' (p - c_j)
    3-D cylinder:                          max(rho - R, 0)^2 + max(|q_z| - H, 0)^2 >= rho_o^2
    capsule:                               |p - s(p)|^2 >= (R + rho_o)^2, s the nearest spine point
    pair:                                  |p_i - p_l|^2 >= (2 r + m_a)^2

with rho_o = m_o + r + backoff > 0 and c_j the obstacle centre moved by j dt v_o. Outside an
obstacle each left-hand side is the squared signed distance, so each row is exactly
sd >= rho_o; the squared max(., 0) terms make them C^1 (|q_k| only matters where
|q_k| > h_k > 0, where it is smooth), which IPOPT handles. Convex meshes have no closed form
here: they get the tangent half-space of :mod:`mpc` at the previous plan (stated in the
SolveInfo message), so the comparison is exact for every other shape.

The NLP is built once per run (``casadi.nlpsol`` over SX expressions, parameters: initial
state, references, obstacle centres) and warm-started each step from the previous solution
shifted by one step, with its multipliers (IPOPT ``warm_start_init_point``). A step is
trusted only if IPOPT returns ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level`` and the
constraint violation recomputed from the NLP's own functions is <= ``accept_violation``;
otherwise the previous plan's next input (shifted plan) or the braking input is used
(``fallback``). The first step is started from a constant-velocity guess.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

try:  # the nlp extra (CasADi and IPOPT, ~280 MB): only this controller needs it
    import casadi as ca
except ImportError:
    ca = None

from mjformation.controllers.barriers import ObstacleTable
from mjformation.controllers.base import Controller
from mjformation.controllers.mpc.params import MpcCostParams
from mjformation.controllers.preview import ReferencePreview
from mjformation.core.types import (
    ACCELERATION,
    FALLBACK,
    SOLVED,
    Command,
    ControlSetup,
    Observation,
    SolveInfo,
)
from mjformation.core.validation import check_integer, check_positive, param
from mjformation.geometry import Box, Capsule, Cylinder, Sphere
from mjformation.qp.braking import braking_input
from mjformation.qp.riccati import dlqr

ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class MpcNlpParams(MpcCostParams):
    """Parameters of ``mpc_nlp``: the MPC problem of ``mpc`` (:class:`MpcCostParams`) and
    IPOPT's settings."""

    tol: float = param(1e-7, doc="IPOPT's convergence tolerance.")
    max_iter: int = param(300, unit="iterations", doc="IPOPT's iteration cap per step.")
    accept_violation: float = param(1e-5, unit="units^2", doc="Largest constraint violation "
                                    "of a trusted solution (the rows are squared distances).")


def _has_expression(ob: Any) -> bool:
    return isinstance(ob, (Sphere, Box, Cylinder, Capsule))


def _obstacle_expr(ca: Any, ob: Any, p: Any, c: Any, inflate: float) -> tuple[Any, float]:
    """(g, lower bound) with g(p) >= lower  <=>  sd(p) >= inflate, for a centre c (SX)."""
    d = ob.dim
    if isinstance(ob, Sphere) or (isinstance(ob, Cylinder) and d == 2):
        diff = p - c
        return ca.dot(diff, diff), (float(ob.radius) + inflate) ** 2
    if isinstance(ob, Box):
        R = np.asarray(ob.rotation, float)
        q = ca.mtimes(R.T, p - c)
        e = ca.fabs(q) - np.asarray(ob.half_sizes, float)
        pos = ca.fmax(e, 0)
        return ca.dot(pos, pos), inflate ** 2
    if isinstance(ob, Cylinder):
        R = np.asarray(ob.rotation, float)
        q = ca.mtimes(R.T, p - c)
        rho = ca.sqrt(q[0] ** 2 + q[1] ** 2 + 1e-12)
        er = ca.fmax(rho - float(ob.radius), 0)
        ez = ca.fmax(ca.fabs(q[2]) - float(ob.half_height), 0)
        return er ** 2 + ez ** 2, inflate ** 2
    if isinstance(ob, Capsule):
        axis = np.asarray(ob.axis, float)
        L = float(ob.half_length)
        t = ca.fmin(ca.fmax(ca.dot(p - c, axis), -L), L)
        diff = p - (c + t * axis)
        return ca.dot(diff, diff), (float(ob.radius) + inflate) ** 2
    raise NotImplementedError(type(ob).__name__)


class MpcNlpController(Controller):
    """Nonlinear MPC with exact obstacle constraints (see the module docstring)."""

    name = "mpc_nlp"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = MpcNlpParams

    def validate_params(self) -> None:
        if ca is None:
            raise ValueError("mpc_nlp needs CasADi: pip install 'mjformation[nlp]'")
        p = self.params
        p.validate()
        check_integer(p, 1, "max_iter")
        check_positive(p, "tol", "accept_violation")

    # ------------------------------------------------------------------ build
    def reset(self, setup: ControlSetup) -> None:
        self.ca = ca
        self.model = m = setup.model
        self.dt = m.dt
        prm = self.params
        self.refs = ReferencePreview(setup.preview)
        N, d, h = m.n_agents, m.dim, prm.horizon
        n = 2 * d
        self.N, self.d, self.h, self.n = N, d, h, n
        self.obstacles = tuple(setup.obstacles)
        self.obs_vel = np.array([np.asarray(getattr(o, "velocity", np.zeros(d)), float)[:d]
                                 for o in self.obstacles]).reshape(-1, d)
        (a00, a01), (a10, a11) = m.A_axis
        b0, b1 = m.B_axis[:, 0]
        X = ca.SX.sym("X", n, N * (h + 1))  # column j N + i: state of agent i at step j
        U = ca.SX.sym("U", d, N * h)
        x0 = ca.SX.sym("x0", n, N)
        Rp = ca.SX.sym("R", n, N * (h + 1))
        Ra = ca.SX.sym("a", d, N * h)
        C = ca.SX.sym("C", d, max(len(self.obstacles), 1))
        self.n_par = x0.numel() + Rp.numel() + Ra.numel() + C.numel()

        def col(j: int, i: int) -> int:
            return j * N + i

        g, lbg, ubg = [], [], []
        kinds: list[str] = []
        for i in range(N):  # initial state
            g.append(X[:, col(0, i)] - x0[:, i])
            lbg += [0.0] * n
            ubg += [0.0] * n
            kinds += ["eq"] * n
        for j in range(h):  # dynamics
            for i in range(N):
                xj, xn, uj = X[:, col(j, i)], X[:, col(j + 1, i)], U[:, col(j, i)]
                pn = a00 * xj[:d] + a01 * xj[d:] + b0 * uj
                vn = a10 * xj[:d] + a11 * xj[d:] + b1 * uj
                g.append(xn - ca.vertcat(pn, vn))
                lbg += [0.0] * n
                ubg += [0.0] * n
                kinds += ["eq"] * n
        self.mesh_obstacles = []
        for o, ob in enumerate(self.obstacles):  # exact obstacle rows
            inflate = float(ob.margin) + m.radius + prm.backoff
            if not _has_expression(ob):
                self.mesh_obstacles.append(o)
                continue
            for j in range(1, h + 1):
                c = C[:, o] + j * self.dt * self.obs_vel[o]
                for i in range(N):
                    expr, lo = _obstacle_expr(ca, ob, X[:d, col(j, i)], c, inflate)
                    g.append(expr)
                    lbg.append(lo)
                    ubg.append(ca.inf)
                    kinds.append("obstacle")
        self.mesh_obstacles = sorted(set(self.mesh_obstacles))
        # mesh obstacles: tangent half-spaces as parameters (n, b) per (j, i, mesh)
        nm = len(self.mesh_obstacles)
        Hn = ca.SX.sym("Hn", d, max(nm * h * N, 1))
        Hb = ca.SX.sym("Hb", max(nm * h * N, 1))
        for k, _o in enumerate(self.mesh_obstacles):
            for j in range(1, h + 1):
                for i in range(N):
                    idx = (k * h + (j - 1)) * N + i
                    g.append(ca.dot(Hn[:, idx], X[:d, col(j, i)]) - Hb[idx])
                    lbg.append(0.0)
                    ubg.append(ca.inf)
                    kinds.append("obstacle")
        if prm.agent_barriers:  # pairs
            c2 = (2.0 * m.radius + prm.agent_margin + prm.backoff) ** 2
            for j in range(1, h + 1):
                for i in range(N):
                    for l in range(i + 1, N):
                        diff = X[:d, col(j, i)] - X[:d, col(j, l)]
                        g.append(ca.dot(diff, diff))
                        lbg.append(c2)
                        ubg.append(ca.inf)
                        kinds.append("pair")
        # cost
        wp, wv, wu = prm.position_weight, prm.velocity_weight, prm.input_weight
        P_term = None
        if prm.terminal_cost == "lqr":
            _, P_term = dlqr(m.A_axis, m.B_axis, np.diag([wp, wv]), np.array([[wu]]))
        J = 0
        for j in range(1, h + 1):
            for i in range(N):
                e = X[:, col(j, i)] - Rp[:, col(j, i)]
                if j == h and P_term is not None:
                    J += (P_term[0, 0] * ca.dot(e[:d], e[:d]) + 2 * P_term[0, 1]
                          * ca.dot(e[:d], e[d:]) + P_term[1, 1] * ca.dot(e[d:], e[d:]))
                else:
                    J += wp * ca.dot(e[:d], e[:d]) + wv * ca.dot(e[d:], e[d:])
        for j in range(h):
            for i in range(N):
                du = U[:, col(j, i)] - (Ra[:, col(j, i)] if prm.feedforward else 0)
                J += wu * ca.dot(du, du)
        z = ca.vertcat(ca.vec(X), ca.vec(U))
        par = ca.vertcat(ca.vec(x0), ca.vec(Rp), ca.vec(Ra), ca.vec(C), ca.vec(Hn), Hb)
        self.nz = z.numel()
        self.nX = X.numel()
        gv = ca.vertcat(*g)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": prm.tol, "ipopt.max_iter": prm.max_iter,
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_strategy": "adaptive"}
        self.solver = ca.nlpsol("mpc_nlp", "ipopt", {"x": z, "p": par, "f": J, "g": gv}, opts)
        self.g_fun = ca.Function("g", [z, par], [gv])
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        self.kinds = np.array(kinds)
        self.n_mesh_rows = nm * h * N
        self._z: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self.plan: tuple[np.ndarray, np.ndarray] | None = None
        self.plan_step = -10
        if nm:
            self.mesh_table = ObstacleTable.build([self.obstacles[o] for o in
                                                   self.mesh_obstacles], d, m.radius,
                                                  prm.backoff)

    # ------------------------------------------------------------------ helpers
    def _unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X (h+1, N, 2d), U (h, N, d)) from z (casadi column-major vec)."""
        h, N, d, n = self.h, self.N, self.d, self.n
        X = z[: self.nX].reshape(N * (h + 1), n).reshape(h + 1, N, n)
        U = z[self.nX:].reshape(N * h, d).reshape(h, N, d)
        return X, U

    def _pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return np.concatenate([X.reshape(-1), U.reshape(-1)])

    def _bounds(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, h = self.model, self.h
        X_lo = np.full((h + 1, self.N, self.n), -np.inf)
        X_hi = np.full((h + 1, self.N, self.n), np.inf)
        steps = np.arange(1, h + 1)[:, None, None]
        vb = np.maximum(m.max_velocity, np.abs(v)[None] - steps * m.B_axis[1, 0] * m.max_input)
        X_lo[1:, :, self.d:] = -vb
        X_hi[1:, :, self.d:] = vb
        U_lo = np.full((h, self.N, self.d), -m.max_input)
        U_hi = np.full((h, self.N, self.d), m.max_input)
        return self._pack(X_lo, U_lo), self._pack(X_hi, U_hi)

    def _guess(self, k: int, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self._z is not None and self.plan_step == k - 1:
            X, U = self._unpack(self._z)
            Xs = np.concatenate([X[1:], X[-1:]])
            Us = np.concatenate([U[1:], U[-1:]])
            return self._pack(Xs, Us)
        h = self.h
        steps = np.arange(h + 1)[:, None, None]
        X = np.concatenate([p[None] + steps * self.dt * v[None],
                            np.broadcast_to(v, (h + 1,) + v.shape)], axis=2)
        return self._pack(X, np.zeros((h, self.N, self.d)))

    def _mesh_params(self, k: int, p: np.ndarray, v: np.ndarray, obs: Observation
                     ) -> tuple[np.ndarray, np.ndarray]:
        h, N, d = self.h, self.N, self.d
        nm = len(self.mesh_obstacles)
        if not nm:
            return np.zeros((1, d)), np.zeros(1)
        if self.plan is not None and self.plan_step == k - 1:
            X = self.plan[0]
            pts = np.concatenate([X[2:, :, :d], X[h:, :, :d] + self.dt * X[h:, :, d:]])
        else:
            pts = p[None] + np.arange(1, h + 1)[:, None, None] * self.dt * v[None]
        Hn = np.zeros((nm, h, N, d))
        Hb = np.zeros((nm, h, N))
        for kk, o in enumerate(self.mesh_obstacles):
            ob = obs.obstacles[o] if len(obs.obstacles) == len(self.obstacles) else \
                self.obstacles[o]
            for j in range(h):
                shift = (j + 1) * self.dt * self.obs_vel[o]
                nn, bb = ob.halfspace(pts[j] - shift, inflate=self.mesh_table.inflate[kk])
                Hn[kk, j] = nn
                Hb[kk, j] = bb + nn @ shift
        return Hn.reshape(-1, d), Hb.reshape(-1)

    # ------------------------------------------------------------------ step
    def __call__(self, obs: Observation) -> Command:
        p = np.asarray(obs.positions, float)
        v = np.asarray(obs.velocities, float)
        h, d = self.h, self.d
        k = obs.step
        samples = [obs.reference] + [self.refs.get(k + j) for j in range(1, h + 1)]
        R = np.concatenate([np.stack([s.positions for s in samples]),
                            np.stack([s.velocities for s in samples])], axis=2)
        a = np.stack([s.accelerations for s in samples[:h]])
        obstacles = obs.obstacles if len(obs.obstacles) == len(self.obstacles) else \
            self.obstacles
        C = np.array([np.asarray(o.center, float)[:d] for o in obstacles]).reshape(-1, d)
        if not len(C):
            C = np.zeros((1, d))
        Hn, Hb = self._mesh_params(k, p, v, obs)
        x0 = np.concatenate([p, v], axis=1)
        par = np.concatenate([x0.reshape(-1), R.reshape(-1), a.reshape(-1), C.reshape(-1),
                              Hn.reshape(-1), Hb.reshape(-1)])
        lbx, ubx = self._bounds(v)
        guess = self._guess(k, p, v)
        kw: dict[str, Any] = {"x0": guess, "p": par, "lbx": lbx, "ubx": ubx,
                              "lbg": self.lbg, "ubg": self.ubg}
        if self._lam_g is not None and self.plan_step == k - 1:
            kw["lam_g0"] = self._lam_g
            kw["lam_x0"] = self._lam_x
        t0 = time.perf_counter()
        res = self.solver(**kw)
        solve_time = time.perf_counter() - t0
        stats = self.solver.stats()
        status = str(stats.get("return_status", ""))
        iters = int(stats.get("iter_count", 0))
        z = np.asarray(res["x"], float).ravel()
        gv = np.asarray(self.g_fun(z, par), float).ravel()
        viol = float(max(0.0, np.max(self.lbg - gv), np.max(gv - self.ubg),
                         np.max(lbx - z), np.max(z - ubx))) if np.all(np.isfinite(z)) else np.inf
        trusted = status in ACCEPTED and viol <= self.params.accept_violation
        if trusted:
            X, U = self._unpack(z)
            self._z = z
            self._lam_g = np.asarray(res["lam_g"], float).ravel()
            self._lam_x = np.asarray(res["lam_x"], float).ravel()
            self.plan = (X, U)
            self.plan_step = k
            umax = self.model.max_input
            msg = f"ipopt: {status}"
            if self.mesh_obstacles:
                msg += "; convex meshes as tangent half-spaces"
            return Command(u=np.clip(U[0], -umax, umax), kind=ACCELERATION, info=SolveInfo(
                status=SOLVED, solver_status=status, iterations=iters, solve_time=solve_time,
                violation=viol, message=msg))
        return self._fallback(k, p, v, status, iters, solve_time, viol)

    def _fallback(self, k: int, p: np.ndarray, v: np.ndarray, status: str, iters: int,
                  solve_time: float, viol: float) -> Command:
        umax = self.model.max_input
        if self.plan is not None and self.plan_step == k - 1 and self.h > 1:
            X, U = self.plan
            u = np.clip(U[1], -umax, umax)
            self.plan = (np.concatenate([X[1:], X[-1:]]), np.concatenate([U[1:], U[-1:]]))
            self._z = self._pack(*self.plan)
            self.plan_step = k
            how = "shifted previous plan"
        else:
            u = braking_input(self.model, p, v)
            self.plan, self._z, self._lam_g = None, None, None
            how = "braking"
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=FALLBACK, solver_status=status, iterations=iters, solve_time=solve_time,
            fallback=True, message=f"{how} fallback: ipopt {status}, violation {viol:.3g}"))
