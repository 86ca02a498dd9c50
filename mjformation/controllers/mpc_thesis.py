"""The thesis' MPC with its obstacle strategy (Algorithm 2.1), for reproducing its numbers.

QP per step over X_0..X_h and U_0..U_{h-1} (the thesis' code, ``mpc_unconstrained.m`` and
``mpc_solver.m``):

    minimise  sum_{j=0..h} 10 |X_j - R_j|^2  (positions and velocities)  [+ |U|^2]
    s.t.      X_0 = x(k), X_{j+1} = A X_j + B U_j, |U| <= u_max (10), no velocity bound,

with R_j the slots at step k + j and the thesis' per-step velocity v = ``ref.velocities *
setup.time_unit`` (its time-base mismatch), no input feed-forward; past the end of the
reference the platform extends it by p += v (the thesis' ``L`` matrix).

Algorithm 2.1, done in :meth:`reset` (or at the first step when the scenario, hence the
initial state, is not known at reset):
  1. simulate the whole episode (``setup.n_steps`` steps) with the controller's own model,
     the cost *with* |U|^2 and no obstacle rows, from the initial state, without noise (the
     thesis' pre-run adds none);
  2. if no agent enters an obstacle (|p - c| < r, the raw circle, as ``hasCollidedCircle``)
     the run is that unconstrained MPC (the thesis returns the pre-run itself, noise-free);
  3. otherwise the run drops |U|^2 and adds, at step k, for every agent i, obstacle and slot
     j = 1..min(h, T - k - 2), the half-plane tangent to the inflated circle (r + margin)
     perpendicular to the line from c to the pre-run position of agent i at step
     k + j + ``preplan_offset``:  n' (p_{ij} - c) >= r + margin, n = unit(p_pre - c).
     ``preplan_offset`` = 1 is what the code does (slot aux - 1 uses x_prev(:, iter + aux));
     the spec's wording "step k + j" is offset 0. The thesis' slope-intercept form divides by
     (y - cy); the unit-normal form here is the same plane without that singularity.
The slot-0 rows the code also adds act on the fixed current state: they are constant, so they
are left out of the QP; if the current position violates one (the thesis' QP would then be
infeasible) by more than 1e-4 (the agent sits on the previous step's active plane up to the
solver residual otherwise) the step is reported ``relaxed`` with that violation.

Failures (never handled in the thesis): an untrusted OSQP answer is re-solved with the rows
softened by an L1 slack per (agent, step) (``relaxed``), then the braking fallback.
Noise: ``plant_velocity_noise()`` is the thesis' 0.05 (U(-0.05, 0.05) on every velocity after
each step) before :meth:`reset` and in the constrained case, and 0.0 once reset has found the
pre-run collision-free (the thesis' no-obstacle numbers are its noise-free pre-run).
Circles: ``.center`` and ``.radius`` (or ``bounding_radius``), as in :mod:`clf_cbf_thesis`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mjformation.controllers.base import (
    ACCELERATION,
    FALLBACK,
    RELAXED,
    SOLVED,
    Command,
    Controller,
    ControlSetup,
    Observation,
    ParamError,
    SolveInfo,
)
from mjformation.controllers.clf_cbf import braking_input
from mjformation.controllers.clf_cbf_thesis import thesis_circles
from mjformation.controllers.mpc import MpcLayout, MpcParams, ReferencePreview
from mjformation.controllers.qp_barriers import ObstacleTable, PairPattern
from mjformation.controllers.qp_osqp import OsqpQp, osqp_settings

THESIS_NOISE = 0.05  # [units/s] half-width of the thesis MPC's velocity disturbance
# [units] a slot-0 row violated by less is the previous step's active plane (solver residual)
SLOT0_TOLERANCE = 1e-4


@dataclass(frozen=True)
class MpcThesisParams:
    """Parameters of ``mpc_thesis``: horizon h (the thesis: 1 or 10); margin [units] added to
    the circle radii (1); state_weight (10) and input_weight (1, pre-run only); preplan_offset
    (1: the code, 0: the spec's wording); eps: OSQP tolerance (tight: the thesis used an
    interior-point solver); velocity_noise [units/s]: the plant disturbance it reports;
    time_base: ``thesis`` (per-step v as the velocity reference) or ``consistent`` (the true
    velocity; used to answer the plateau question in docs/thesis.md)."""

    horizon: int = 10
    margin: float = 1.0
    state_weight: float = 10.0
    input_weight: float = 1.0
    preplan_offset: int = 1
    eps: float = 1e-6
    velocity_noise: float = THESIS_NOISE
    time_base: str = "thesis"


class MpcThesisController(Controller):
    """The thesis' MPC with Algorithm 2.1 (see the module docstring)."""

    name = "mpc_thesis"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = MpcThesisParams

    def validate_params(self) -> None:
        p = self.params
        if isinstance(p.horizon, bool) or not isinstance(p.horizon, int) or p.horizon < 1:
            raise ParamError("horizon", f"must be an integer >= 1, got {p.horizon!r}")
        if p.time_base not in ("thesis", "consistent"):
            raise ParamError("time_base", "must be thesis or consistent")
        for name in ("margin", "velocity_noise"):
            if not np.isfinite(getattr(p, name)) or getattr(p, name) < 0:
                raise ParamError(name, "must be >= 0")
        for name in ("state_weight", "input_weight", "eps"):
            if not getattr(p, name) > 0:
                raise ParamError(name, "must be > 0")
        if p.preplan_offset not in (0, 1):
            raise ParamError("preplan_offset", "must be 0 or 1")
        self.constrained: bool | None = None  # decided by the pre-run

    def plant_velocity_noise(self) -> float | None:
        if self.constrained is False:
            return 0.0
        return self.params.velocity_noise

    # ------------------------------------------------------------------ set-up
    def _layout(self, obstacles: bool, input_weight: float, soft: bool) -> MpcLayout:
        p = self.params
        n_obs = len(self.radii) if obstacles else 0
        mp = MpcParams(horizon=p.horizon, position_weight=p.state_weight,
                       velocity_weight=p.state_weight, input_weight=input_weight,
                       feedforward=False, obstacles=n_obs > 0,
                       max_obstacles_per_agent=n_obs, agent_barriers=False, backoff=0.0)
        table = ObstacleTable.build(self.obstacles if n_obs else (), self.model.dim, 0.0, 0.0)
        return MpcLayout(self.model, mp, table, PairPattern(self.model.n_agents),
                         input_weight=input_weight, state_weight_at_zero=True, soft=soft,
                         velocity_bounds=False)

    def reset(self, setup: ControlSetup) -> None:
        self.model = setup.model
        self.dt = setup.model.dt
        self.n_steps = setup.n_steps
        self.obstacles = tuple(setup.obstacles)
        self.centers, radii = thesis_circles(self.obstacles, self.model.dim)
        self.raw_radii = radii
        self.radii = radii + self.params.margin
        self.refs = ReferencePreview(setup.preview, setup.time_unit
                                     if self.params.time_base == "thesis" else 1.0)
        self.settings = osqp_settings(eps_abs=self.params.eps, eps_rel=self.params.eps,
                                      max_iter=20000)
        self.free = self._layout(False, self.params.input_weight, soft=False)
        self.qp_free: OsqpQp | None = None
        self.pre_positions: np.ndarray | None = None
        self.constrained = None
        if setup.scenario is not None:
            from mjformation.scenario.initial import initial_state

            p0, v0 = initial_state(setup.scenario)
            self._prerun(np.asarray(p0, float), np.asarray(v0, float))

    def _solve_free(self, k: int, p: np.ndarray, v: np.ndarray, ref_now=None):
        lay = self.free
        r_p, r_v, _ = self.refs.window(k, self.params.horizon, ref_now)
        q = lay.set_reference(r_p, r_v, None)
        lay.state_bounds(p, v)
        t0 = time.perf_counter()
        if self.qp_free is None:
            A = lay.A.copy()
            A.data = lay.Ax()
            self.qp_free = OsqpQp(lay.P, q, A, lay.l, lay.u, self.settings)
        else:
            self.qp_free.update(q=q, l=lay.l, u=lay.u)
        sol = self.qp_free.solve()
        return sol, time.perf_counter() - t0

    def _prerun(self, p0: np.ndarray, v0: np.ndarray) -> None:
        """Algorithm 2.1, step 1: the whole episode without obstacle rows, no noise."""
        A_axis, B_axis = self.model.A_axis, self.model.B_axis
        T = self.n_steps
        pos = np.empty((T + 1,) + p0.shape)
        p, v = p0.copy(), v0.copy()
        pos[0] = p
        for k in range(T):
            sol, _ = self._solve_free(k, p, v)
            if sol.trusted:
                u = np.clip(self.free.split(sol.x)[1][0], -self.model.max_input,
                            self.model.max_input)
            else:
                u = braking_input(self.model, p, v)
            p, v = (A_axis[0, 0] * p + A_axis[0, 1] * v + B_axis[0, 0] * u,
                    A_axis[1, 0] * p + A_axis[1, 1] * v + B_axis[1, 0] * u)
            pos[k + 1] = p
        self.pre_positions = pos
        hit = False
        if len(self.raw_radii):
            dist = np.linalg.norm(pos[1:, :, None, :] - self.centers[None, None], axis=-1)
            hit = bool(np.any(dist < self.raw_radii[None, None, :]))
        self.constrained = hit
        if hit:
            self.hard = self._layout(True, 0.0, soft=False)
            self.soft = self._layout(True, 0.0, soft=True)
            self.qp_hard: OsqpQp | None = None
            self.qp_soft: OsqpQp | None = None

    # ------------------------------------------------------------------ rows
    def thesis_rows(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n (h, N, n_o, d), b (h, N, n_o), active (h, N, n_o)) of step k: the tangent
        half-planes n' p >= n' c + r + margin from the pre-run positions."""
        h = self.params.horizon
        assert self.pre_positions is not None
        T = self.n_steps
        j = np.arange(1, h + 1)
        idx = k + j + self.params.preplan_offset
        active_j = (j <= T - k - 2) & (idx <= T)
        pts = self.pre_positions[np.minimum(idx, T)]  # (h, N, d)
        diff = pts[:, :, None, :] - self.centers[None, None]  # (h, N, n_o, d)
        norm = np.linalg.norm(diff, axis=-1, keepdims=True)
        n = np.where(norm > 1e-12, diff / np.maximum(norm, 1e-300), 0.0)
        b = np.einsum("jnod,od->jno", n, self.centers) + self.radii[None, None, :]
        active = np.broadcast_to(active_j[:, None, None], b.shape) & (norm[..., 0] > 1e-12)
        return n, b, np.array(active)

    def _slot0_violation(self, k: int, p: np.ndarray) -> float:
        """How far the current position violates the code's constant slot-0 rows."""
        assert self.pre_positions is not None
        T = self.n_steps
        if k >= T - 1 or not len(self.radii):
            return 0.0
        idx = min(k + self.params.preplan_offset, T)
        diff = self.pre_positions[idx][:, None, :] - self.centers[None]
        norm = np.linalg.norm(diff, axis=-1, keepdims=True)
        n = diff / np.maximum(norm, 1e-12)
        lhs = np.einsum("nod,nod->no", n, p[:, None, :] - self.centers[None])
        return float(max(0.0, np.max(self.radii[None, :] - lhs)))

    # ------------------------------------------------------------------ step
    def __call__(self, obs: Observation) -> Command:
        p = np.asarray(obs.positions, float)
        v = np.asarray(obs.velocities, float)
        if self.constrained is None:  # no scenario at reset: Algorithm 2.1 now
            self._prerun(p, v)
        if not self.constrained:
            sol, st = self._solve_free(obs.step, p, v, obs.reference)
            if sol.trusted:
                return self._command(self.free, sol, st, [sol.status], 0.0)
            return Command(u=braking_input(self.model, p, v), kind=ACCELERATION,
                           info=SolveInfo(status=FALLBACK, solver_status=sol.status,
                                          solve_time=st, fallback=True,
                                          message="braking fallback: untrusted QP"))
        n, b, active = self.thesis_rows(obs.step)
        statuses = []
        solve_time = 0.0
        iters = 0
        sol = None
        for lay_name in ("hard", "soft"):
            lay: MpcLayout = getattr(self, lay_name)
            r_p, r_v, _ = self.refs.window(obs.step, self.params.horizon, obs.reference)
            q = lay.set_reference(r_p, r_v, None)
            lay.state_bounds(p, v)
            lay.set_obstacle_rows(n, b, active)
            qp = getattr(self, f"qp_{lay_name}")
            t0 = time.perf_counter()
            if qp is None:
                A = lay.A.copy()
                A.data = lay.Ax()
                qp = OsqpQp(lay.P, q, A, lay.l, lay.u, self.settings)
                setattr(self, f"qp_{lay_name}", qp)
            else:
                qp.update(q=q, l=lay.l, u=lay.u, Ax=lay.Ax())
            sol = qp.solve()
            solve_time += time.perf_counter() - t0
            statuses.append(sol.status)
            iters += sol.iterations
            if sol.trusted:
                return self._command(lay, sol, solve_time, statuses,
                                     self._slot0_violation(obs.step, p), iters)
        u = braking_input(self.model, p, v)
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=FALLBACK, solver_status=statuses[-1], iterations=iters,
            solve_time=solve_time, fallback=True,
            message=f"braking fallback after: {', '.join(statuses)}"))

    def _command(self, lay: MpcLayout, sol, solve_time: float, statuses: list[str],
                 slot0: float, iters: int | None = None) -> Command:
        X, U, slacks = lay.split(sol.x)
        umax = self.model.max_input
        u = np.clip(U[0], -umax, umax)
        slack = float(np.max(slacks, initial=0.0))
        relaxed = slack > 1e-4 or slot0 > SLOT0_TOLERANCE
        viol = max(lay.hard_violation(sol.x), slot0)
        msg = "unconstrained (pre-run collision-free)" if lay is self.free else (
            "tangent planes from the pre-run" + (f"; slot-0 row violated by {slot0:.3g}"
                                                 if slot0 > SLOT0_TOLERANCE else ""))
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=RELAXED if relaxed else SOLVED, solver_status=statuses[-1],
            iterations=sol.iterations if iters is None else iters, solve_time=solve_time,
            slack=slack if slack > 1e-4
            else 0.0, violation=viol, message=msg))
