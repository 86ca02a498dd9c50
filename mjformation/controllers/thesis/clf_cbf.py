"""The thesis' CLF-CBF QP, exactly as its code wrote it (for reproducing its numbers).

One QP per step over the stacked input u (N d,) and a scalar relaxation w:

    minimise   |u|^2 + 0.1 w^2
    subject to e' A e + e' B u <= w                        (CLF, e = x - r stacked)
               -u_max <= u <= u_max                         (the thesis: 10)
               p' Ac p + p' Bc u_i - (r_o + m)^2 >= 0       (CBF, every agent i, obstacle o)

A, B: the stacked plant (block diagonal of A_i = kron(A_axis, I_d), B_i = kron(B_axis, I_d);
at dt = 0.5 the thesis' A_axis = [[1, 0.5], [0, 1]], B_axis = [[0.125], [0.5]], which is the
platform's exact model). p = x_i - [c_o; 0]; Ac = diag(I_d, 0) A_i; Bc = (kron([[1, 1],
[0, 0]], I_d)) B_i. Obstacles are circles (spheres in 3-D): centre ``.center`` and radius
``.radius`` (or ``bounding_radius`` for shapes without one), inflated by ``margin`` (1).
The velocity reference is the thesis' per-step v = ``ref.velocities * setup.time_unit``
(its time-base mismatch). There is no class-K decay term and no agent-agent row; the CLF row
is not a decrease condition (e' A e is not a Lyapunov function). These flaws are the thesis'
and stay here; :mod:`clf_cbf` is the corrected controller.

Solver failures (which the thesis never handled): stage 0 is the thesis QP; if OSQP does not
return a trusted answer, stage 1 adds one slack per obstacle row (cost 1e5 sigma + sigma^2,
status ``relaxed``); if that fails too, the braking fallback u = clip(-v / dt) (``fallback``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mjformation.controllers.base import Controller
from mjformation.core.types import (
    ACCELERATION,
    FALLBACK,
    RELAXED,
    SOLVED,
    AgentModel,
    Command,
    ControlSetup,
    Observation,
    SolveInfo,
)
from mjformation.core.validation import ParamError, check_positive, param
from mjformation.qp.braking import braking_input
from mjformation.qp.matrices import QpMatrices
from mjformation.qp.osqp import OsqpQp, csc_with_map, osqp_settings

INF = np.inf


def thesis_circles(obstacles: Sequence, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(centers (n_o, d), radii (n_o,)) of the obstacles read as circles/spheres: ``.radius``
    when the shape has one (sphere, cylinder, capsule), else ``bounding_radius``."""
    centers = np.array([np.asarray(o.center, float)[:dim] for o in obstacles]).reshape(-1, dim)
    radii = np.array([float(getattr(o, "radius", None) or o.bounding_radius)
                      for o in obstacles])
    return centers, radii


@dataclass(frozen=True)
class ClfCbfThesisParams:
    """Parameters of ``clf_cbf_thesis`` (units and meanings in the field metadata; the
    plateau question that ``time_base`` answers is in docs/thesis.md)."""

    margin: float = param(1.0, unit="units", doc="added to every circle radius (the thesis: 1)")
    relax_weight: float = param(
        0.1,
        doc="weight of the relaxation w in the cost (the thesis: 0.1)")
    eps: float = param(
        1e-6,
        doc="OSQP tolerance (tight: the thesis used an interior-point solver)")
    time_base: str = param(
        "thesis",
        doc="`thesis` (per-step v as the velocity reference) or `consistent` (the true velocity)")


# The thesis' rows are quadratic in the state (e'Ae, p'Ac p - (r+1)^2: magnitudes ~1e2-1e3 at a
# slot shift), so OSQP's relative tolerance 1e-6 leaves absolute residuals near 1e-3 on a
# correct answer; the default 1e-4 acceptance (sized for the default controllers' metre-scale
# rows) would reject those and brake. 1e-2 on rows of that size is still a 1e-5 relative check.
THESIS_ACCEPT_VIOLATION = 1e-2


class ThesisClfLayout:
    """Variables [u (N d), w | sigma (N n_o) in stage 1]; rows CLF | box | obstacle (N n_o) |
    sigma >= 0 (stage 1)."""

    def __init__(self, model: AgentModel, n_obstacles: int, relax_weight: float):
        N, d = model.n_agents, model.dim
        self.N, self.d, self.no = N, d, n_obstacles
        self.nu = N * d
        Ai, Bi = model.agent_matrices
        self.Ai, self.Bi = Ai, Bi
        sel = np.zeros((2 * d, 2 * d))
        sel[:d, :d] = np.eye(d)
        self.Ac = sel @ Ai
        self.Bc = np.kron(np.array([[1.0, 1.0], [0.0, 0.0]]), np.eye(d)) @ Bi
        nu, no = self.nu, N * n_obstacles
        self.n_rows_obs = no
        rows = [np.zeros(nu + 1, np.int64), 1 + np.arange(nu)]
        cols = [np.arange(nu + 1), np.arange(nu)]
        agent_cols = np.arange(nu).reshape(N, d)
        rows.append(np.repeat(1 + nu + np.arange(no), d))  # row (i, o) = 1 + nu + i n_o + o
        cols.append(np.repeat(agent_cols, n_obstacles, axis=0).ravel())
        coo_r, coo_c = np.concatenate(rows), np.concatenate(cols)
        self.m0, self.n0 = 1 + nu + no, nu + 1
        self.A0, self.perm0 = csc_with_map(coo_r, coo_c, (self.m0, self.n0))
        self.nnz0 = len(coo_r)
        er = np.concatenate([1 + nu + np.arange(no), self.m0 + np.arange(no)])
        ec = np.concatenate([self.n0 + np.arange(no)] * 2)
        self.A1, _ = csc_with_map(np.concatenate([coo_r, er]), np.concatenate([coo_c, ec]),
                                  (self.m0 + no, self.n0 + no))
        assert np.array_equal(self.A1.indices[: self.nnz0], self.A0.indices)
        self.P0 = sp.diags(np.concatenate([np.full(nu, 2.0), [2.0 * relax_weight]]),
                           format="csc")
        self.P1 = sp.diags(np.concatenate([np.full(nu, 2.0), [2.0 * relax_weight],
                                           np.full(no, 2.0)]), format="csc")
        self.q1_tail = np.full(no, 1e5)

    def values(self, p: np.ndarray, v: np.ndarray, r_p: np.ndarray, r_v: np.ndarray,
               centers: np.ndarray, radii: np.ndarray, u_max: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, Ax (CSC order), l, u) of the stage-0 QP at state (p, v) (N, d)."""
        e = np.concatenate([p - r_p, v - r_v], axis=1)  # (N, 2d), x = [p; v] per agent
        eAe = float(np.einsum("ni,ij,nj->", e, self.Ai, e))
        eB = e @ self.Bi  # (N, d): the row of e' B u
        coo = [eB.ravel(), [-1.0], np.ones(self.nu)]
        l = [[-INF], np.full(self.nu, -u_max)]
        u = [[-eAe], np.full(self.nu, u_max)]
        if self.no:
            x = np.concatenate([p, v], axis=1)
            pc = x[:, None, :] - np.concatenate([centers, np.zeros_like(centers)],
                                                axis=1)[None, :, :]  # (N, n_o, 2d)
            quad = np.einsum("noi,ij,noj->no", pc, self.Ac, pc)
            lin = pc @ self.Bc  # (N, n_o, d)
            coo.append(lin.ravel())
            l.append(((radii[None, :]) ** 2 - quad).ravel())
            u.append(np.full(self.N * self.no, INF))
        return (np.zeros(self.n0), np.concatenate(coo)[self.perm0], np.concatenate(l),
                np.concatenate(u))

    def stage1(self, q: np.ndarray, Ax: np.ndarray, l: np.ndarray, u: np.ndarray):
        no = self.n_rows_obs
        return (np.concatenate([q, self.q1_tail]), np.concatenate([Ax, np.ones(2 * no)]),
                np.concatenate([l, np.zeros(no)]), np.concatenate([u, np.full(no, INF)]))


class ClfCbfThesisController(Controller):
    """The thesis' CLF-CBF QP (see the module docstring)."""

    name = "clf_cbf_thesis"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = ClfCbfThesisParams

    def validate_params(self) -> None:
        p = self.params
        check_positive(p, "margin", allow_zero=True)
        check_positive(p, "relax_weight")
        if not p.eps > 0:
            raise ParamError("eps", f"must be > 0, got {p.eps!r}")
        if p.time_base not in ("thesis", "consistent"):
            raise ParamError("time_base", "must be thesis or consistent")

    def reset(self, setup: ControlSetup) -> None:
        self.model = setup.model
        self.time_unit = setup.time_unit if self.params.time_base == "thesis" else 1.0
        self.centers, radii = thesis_circles(setup.obstacles, self.model.dim)
        self.radii = radii + self.params.margin
        self.layout = ThesisClfLayout(self.model, len(self.radii), self.params.relax_weight)
        self.settings = osqp_settings(eps_abs=self.params.eps, eps_rel=self.params.eps,
                                      max_iter=20000)
        self.qp0: OsqpQp | None = None
        self.qp1: OsqpQp | None = None
        self.last_w = 0.0

    def build_qp(self, obs: Observation, stage: int = 0) -> QpMatrices:
        """The thesis QP of this observation (for tests), stage 0 or 1."""
        q, Ax, l, u = self._values(obs)
        lay = self.layout
        if stage == 1:
            q, Ax, l, u = lay.stage1(q, Ax, l, u)
        A = (lay.A0 if stage == 0 else lay.A1).copy()
        A.data = Ax
        return QpMatrices(P=lay.P0 if stage == 0 else lay.P1, q=q, A=A, l=l, u=u)

    def _solve_stage(self, stage: int, q: np.ndarray, Ax: np.ndarray, l: np.ndarray,
                     u: np.ndarray):
        """Solve stage 0 (hard rows) or 1 (relaxed rows): set up on first use, then update."""
        lay = self.layout
        qp = self.qp0 if stage == 0 else self.qp1
        if qp is None:
            A = (lay.A0 if stage == 0 else lay.A1).copy()
            A.data = Ax.copy()
            qp = OsqpQp(lay.P0 if stage == 0 else lay.P1, q, A, l, u, self.settings,
                        accept_violation=THESIS_ACCEPT_VIOLATION)
            if stage == 0:
                self.qp0 = qp
            else:
                self.qp1 = qp
        else:
            qp.update(q=q, l=l, u=u, Ax=Ax)
        return qp.solve()

    def _values(self, obs: Observation):
        ref = obs.reference
        centers = self.centers
        if obs.obstacles is not None and len(obs.obstacles) == len(self.radii) and \
                len(self.radii):
            centers = thesis_circles(obs.obstacles, self.model.dim)[0]
        return self.layout.values(np.asarray(obs.positions, float),
                                  np.asarray(obs.velocities, float), ref.positions,
                                  ref.velocities * self.time_unit, centers, self.radii,
                                  self.model.max_input)

    def __call__(self, obs: Observation) -> Command:
        lay = self.layout
        q, Ax, l, u = self._values(obs)
        statuses = []
        t0 = time.perf_counter()
        sol = self._solve_stage(0, q, Ax, l, u)
        iters = sol.iterations
        statuses.append(sol.status)
        stage = 0
        if not sol.trusted and lay.no:
            sol = self._solve_stage(1, *lay.stage1(q, Ax, l, u))
            iters += sol.iterations
            statuses.append(sol.status)
            stage = 1
        solve_time = time.perf_counter() - t0
        lay.A0.data[:] = Ax
        if not sol.trusted:
            uu = braking_input(self.model, np.asarray(obs.positions), np.asarray(obs.velocities))
            z = np.concatenate([uu.ravel(), [0.0]])
            viol = self._violation(z, l, u)
            return Command(u=uu, kind=ACCELERATION, info=SolveInfo(
                status=FALLBACK, solver_status=statuses[-1], iterations=iters,
                solve_time=solve_time, violation=viol, fallback=True,
                message=f"braking fallback after: {', '.join(statuses)}"))
        umax = self.model.max_input
        uu = np.clip(sol.x[: lay.nu], -umax, umax)
        self.last_w = float(sol.x[lay.nu])
        z = np.concatenate([uu, [self.last_w]])
        viol = self._violation(z, l, u)
        slack = float(np.max(sol.x[lay.n0:], initial=0.0)) if stage else 0.0
        return Command(u=uu.reshape(lay.N, lay.d), kind=ACCELERATION, info=SolveInfo(
            status=SOLVED if stage == 0 else RELAXED, solver_status=statuses[-1],
            iterations=iters, solve_time=solve_time, slack=slack, violation=viol,
            message=f"w={self.last_w:.4g}" + ("" if stage == 0 else
                                              f"; obstacle slack after {statuses[0]}")))

    def _violation(self, z: np.ndarray, l: np.ndarray, u: np.ndarray) -> float:
        az = self.layout.A0 @ z
        return float(max(0.0, np.max(l - az), np.max(az - u)))
