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
     the run is that unconstrained MPC (the thesis returns the pre-run itself, noise-free):
     at a step whose observed state equals the pre-run's (to 1e-9) the pre-run's command is
     returned (the same QP up to rounding, with its status); any other state is solved;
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

**Condensed QP (how it is solved; the same problem).** Per axis column (agent i, axis c) the
state s = [p; v] obeys s_j = Phi_j s_0 + Gamma_j u (j = 1..h, u = U_{0..h-1} of that column),
so with rho_j = R_j - Phi_j s_0 the cost is, up to a constant and a factor 2,

    1/2 u' H u + c' u,   H = w sum_j Gamma_j' Gamma_j + w_u I  (h, h),
                         c = -w sum_j Gamma_j' rho_j,

the same H for every column (block diagonal over the N d columns; positive definite even with
w_u = 0, because u -> (v_1..v_h) is invertible). Rows: the input box -u_max <= u <= u_max and
the half-planes n' (Phi_j^p s_0 + Gamma_j^p u_i) >= b (agent i's d columns). X_0's term is a
constant, so the slot-0 reference does not enter. H and its inverse are built once per run;
per step only c, the half-plane coefficients and the bounds are recomputed.

No row couples two agents, so the stacked QP is N independent blocks (d h inputs each, plus
h slacks in the L1 problem); each block is solved exactly by :func:`solve_dense_qp`, the
Goldfarb-Idnani dual active-set method (strictly convex QP, no feasible start needed,
finite, certifies infeasibility), warm-started with the previous step's active set shifted by
one horizon step. Blocks with no guessed row are first tried at once: the closed-form LQ
tracking solution (one matrix product for all agents), kept only if it meets the box and every
half-plane. Small blocks also keep every dense product below OpenBLAS' threading threshold
(on the shared 2-core VM the threaded 100-150-variable products of a stacked dense QP were at
times 10-30x slower). An answer is trusted
only when its status is ``solved``, and that status is given only after the KKT conditions are
checked from the data: primal violation <= ``eps`` [row units], multipliers >= -eps (relative),
stationarity |H x + c - A_W' lambda| <= eps (relative).

Failures (never handled in the thesis): an untrusted hard answer (infeasible or not verified)
is re-solved with the rows softened by an L1 slack sigma per (agent, step) shared by that
agent's rows at that step, cost + 1000 sum sigma + sum sigma^2 (``relaxed`` when a slack
exceeds 1e-4), then the braking fallback u = clip(-v / dt).
Noise: ``thesis_velocity_noise()`` is the thesis' 0.05 (U(-0.05, 0.05) on every velocity after
each step) before :meth:`reset` and in the constrained case, and 0.0 once reset has found the
pre-run collision-free (the thesis' no-obstacle numbers are its noise-free pre-run).
Circles: ``.center`` and ``.radius`` (or ``bounding_radius``), as in :mod:`clf_cbf_thesis`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mjformation.controllers.base import Controller
from mjformation.controllers.thesis.clf_cbf import thesis_circles
from mjformation.controllers.thesis.plant import ThesisPlant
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
from mjformation.core.validation import ParamError, check_integer, check_positive, param
from mjformation.qp.braking import braking_input
from mjformation.qp.dense_dual import QP_SOLVED, QP_UNVERIFIED, solve_dense_qp

THESIS_NOISE = 0.05  # [units/s] half-width of the thesis MPC's velocity disturbance
# [units] a slot-0 row violated by less is the previous step's active plane (solver residual)
SLOT0_TOLERANCE = 1e-4
SLACK_WEIGHT = 1000.0  # L1 weight of the relaxation slack (sigma^2 is added too)
SLACK_TOLERANCE = 1e-4  # [units] slacks above it make a step ``relaxed``
# [units, units/s] a state this close to the pre-run's gets the pre-run's answer (the QP's
# solution is Lipschitz in the state: the difference is far below the KKT tolerance eps)
REPLAY_TOLERANCE = 1e-9

# ---------------------------------------------------------------------- condensed model
def stack_reference(ref_p: np.ndarray, ref_v: np.ndarray) -> np.ndarray:
    """(K, 2, N d) table of [position; velocity] per step from ref_p, ref_v (K, N, d): the
    window of steps k+1..k+h is ``table[k+1 : k+h+1].reshape(2 h, N d)``."""
    K = len(ref_p)
    return np.stack([ref_p.reshape(K, -1), ref_v.reshape(K, -1)], axis=1)


def prediction_matrices(model: AgentModel, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Per axis s_{j+1} = Phi[j] s_0 + Gamma[j] u for j = 0..h-1: Phi (h, 2, 2),
    Gamma (h, 2, h) (Gamma[j, :, t] = A^{j-t} B for t <= j, else 0), s = [p; v]."""
    A = np.asarray(model.A_axis, float)
    B = np.asarray(model.B_axis, float)[:, 0]
    Phi = np.empty((h, 2, 2))
    Gam = np.zeros((h, 2, h))
    Ak = np.eye(2)
    powers = [np.eye(2)]
    for j in range(h):
        Ak = A @ Ak
        Phi[j] = Ak
        powers.append(Ak)
    for j in range(h):
        for t in range(j + 1):
            Gam[j, :, t] = powers[j - t] @ B
    return Phi, Gam


@dataclass(frozen=True)
class StepSolution:
    """The answer of one step's condensed QP over all agents: x (N, n_a); status: ``solved``
    if every agent's block is, else the first failing block's word; iterations (sum);
    violation [row units] (max over agents); active (N, m_a) row masks."""

    x: np.ndarray
    status: str
    iterations: int
    violation: float
    active: np.ndarray

    @property
    def trusted(self) -> bool:
        return self.status == QP_SOLVED


class CondensedProblem:
    """The condensed QP of one run (see the module docstring), one block per agent: the
    agents share no row, so the stacked QP is the N independent blocks (solved per block, so
    every dense product stays small).

    Block variables (n_a = d h [+ h]): u[c h + t] (axis c, step t), then (soft) sigma[j].
    Block rows (m_a = 2 d h + n_o h [+ h]; ``b = -inf`` switches a row off): u >= -u_max,
    -u >= -u_max, half-planes (o, j) [+ sigma_j], then (soft) sigma >= 0.
    Cost per block: 1/2 x' H x + c' x, H = diag(kron(I_d, H_axis), I_h) (soft: the sparse
    form's sigma^2 + rho sigma, halved like the rest).
    """

    def __init__(self, model: AgentModel, h: int, weight: float, input_weight: float,
                 n_obstacles: int, soft: bool):
        N, d = model.n_agents, model.dim
        self.N, self.d, self.h = N, d, h
        self.n_o = n_obstacles
        self.soft = soft
        self.ncol = N * d
        self.nu = d * h  # inputs per block
        self.ns = h if soft else 0
        self.n = self.nu + self.ns
        self.Phi, self.Gam = prediction_matrices(model, h)
        G2 = self.Gam.reshape(2 * h, h)  # rows (j, [p, v])
        self.Phi2 = self.Phi.reshape(2 * h, 2)
        self.Gw = weight * G2.T  # (h, 2h): c_cols = Gw (Phi2 s0 - R)
        self.Gp = self.Gam[:, 0, :]  # (h, h) position response p_{j+1} <- u_t
        H_axis = weight * G2.T @ G2 + input_weight * np.eye(h)
        Hinv_axis = np.linalg.inv(H_axis)
        H = np.zeros((self.n, self.n))
        Hinv = np.zeros((self.n, self.n))
        H[: self.nu, : self.nu] = np.kron(np.eye(d), H_axis)
        Hinv[: self.nu, : self.nu] = np.kron(np.eye(d), 0.5 * (Hinv_axis + Hinv_axis.T))
        if soft:
            H[self.nu:, self.nu:] = np.eye(h)
            Hinv[self.nu:, self.nu:] = np.eye(h)
        self.H, self.Hinv = H, Hinv
        self.n_box = 2 * self.nu
        self.n_plane = n_obstacles * h
        self.m = self.n_box + self.n_plane + self.ns
        A = np.zeros((self.m, self.n))
        b = np.full(self.m, -np.inf)
        A[: self.nu, : self.nu] = np.eye(self.nu)
        A[self.nu: self.n_box, : self.nu] = -np.eye(self.nu)
        b[: self.n_box] = -model.max_input
        if soft:
            A[self.n_box + self.n_plane:, self.nu:] = np.eye(h)
            b[self.n_box + self.n_plane:] = 0.0
            o, j = np.meshgrid(np.arange(n_obstacles), np.arange(h), indexing="ij")
            A[self.n_box + (o * h + j).ravel(), self.nu + j.ravel()] = 1.0
        self.A = np.repeat(A[None], N, axis=0)  # (N, m_a, n_a)
        self.b = np.repeat(b[None], N, axis=0)  # (N, m_a)
        self.c = np.zeros((N, self.n))
        self.c[:, self.nu:] = 0.5 * SLACK_WEIGHT
        self._shift = self._shift_index()

    def set_state(self, p: np.ndarray, v: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Linear cost for the current state p, v (N, d) and the references at steps
        k+1..k+h stacked as R (2h, N d) (rows (j, [position, velocity]), columns i d + c,
        see :func:`stack_reference`); returns the free predicted positions Phi^p s_0 (h, N, d).
        """
        S0 = np.empty((2, self.ncol))
        S0[0] = p.ravel()
        S0[1] = v.ravel()
        free = self.Phi2 @ S0  # (2h, N d)
        self.c[:, : self.nu] = (self.Gw @ (free - R)).T.reshape(self.N, self.nu)
        return free.reshape(self.h, 2, self.N, self.d)[:, 0]

    def set_planes(self, n: np.ndarray, b: np.ndarray, active: np.ndarray,
                   free_p: np.ndarray) -> None:
        """Half-planes n' p_{j+1, i} >= b for (h, N, n_o): n (h, N, n_o, d), b, active, with
        free_p (h, N, d) from :meth:`set_state`."""
        lo, hi = self.n_box, self.n_box + self.n_plane
        # coefficient on u[c h + t] of block i's row (o, j): n_c Gp[j, t]
        coef = np.einsum("jiod,jt->iojdt", n, self.Gp)
        self.A[:, lo:hi, : self.nu] = coef.reshape(self.N, self.n_plane, self.nu)
        off = b - np.einsum("jiod,jid->jio", n, free_p)
        self.b[:, lo:hi] = np.where(active, off, -np.inf).transpose(1, 2, 0).reshape(
            self.N, self.n_plane)

    def _shift_index(self) -> np.ndarray:
        """(m_a,) old row feeding each new row in :meth:`shift_active`: the row of horizon
        step t takes the old row of step t + 1; the last step keeps its own."""
        h = self.h
        nxt = np.minimum(np.arange(h) + 1, h - 1)
        box = np.arange(self.n_box).reshape(2, self.d, h)[:, :, nxt]
        plane = self.n_box + np.arange(self.n_plane).reshape(self.n_o, h)[:, nxt]
        sig = self.n_box + self.n_plane + np.arange(self.ns)[nxt] if self.soft \
            else np.zeros(0, int)
        return np.concatenate([box.ravel(), plane.ravel(), sig.ravel()]).astype(int)

    def shift_active(self, active: np.ndarray) -> np.ndarray:
        """(N, m_a) guess for the next step from this step's active rows (N, m_a)."""
        return active[:, self._shift]

    def solve(self, warm: np.ndarray | None, eps: float) -> StepSolution:
        """Every block by :func:`solve_dense_qp`, warm-started from ``warm`` (N, m_a) (None:
        cold). Blocks with no guessed row whose unconstrained minimiser meets every row are
        done in one batched check (the KKT conditions hold with no active row); the rest go
        through the active-set iterations."""
        N = self.N
        x = -(self.c @ self.Hinv)  # (N, n_a): unconstrained minimisers
        s = np.einsum("imn,in->im", self.A, x) - self.b
        smin = s.min(axis=1)
        easy = smin >= -1e-9
        if warm is not None:
            easy &= ~(warm & np.isfinite(self.b)).any(axis=1)
        active = np.zeros((N, self.m), bool)
        stat = np.abs(x @ self.H + self.c).max(axis=1) / np.maximum(
            1.0, np.abs(self.c).max(axis=1))
        status, iters = QP_SOLVED, 0
        viol = float(max(0.0, -float(smin[easy].min(initial=0.0))))
        if np.any(stat[easy] > eps):
            status = QP_UNVERIFIED
        for i in np.flatnonzero(~easy):
            r = solve_dense_qp(self.H, self.Hinv, self.c[i], self.A[i], self.b[i],
                               None if warm is None else warm[i], eps=eps)
            x[i] = r.x
            active[i, r.active] = True
            iters += r.iterations
            viol = max(viol, r.violation)
            if r.status != QP_SOLVED and status == QP_SOLVED:
                status = r.status
        return StepSolution(x=x, status=status, iterations=iters, violation=viol,
                            active=active)

    def first_input(self, x: np.ndarray) -> np.ndarray:
        """U_0 (N, d) of a solution x (N, n_a)."""
        return x[:, : self.nu].reshape(self.N, self.d, self.h)[:, :, 0]

    def slacks(self, x: np.ndarray) -> np.ndarray:
        return x[:, self.nu:]


# ---------------------------------------------------------------------- controller
@dataclass(frozen=True)
class MpcThesisParams:
    """Parameters of ``mpc_thesis`` (units and meanings in the field metadata; the
    plateau question that ``time_base`` answers is in docs/thesis.md)."""

    horizon: int = param(10, doc="prediction horizon h (the thesis: 1 or 10)")
    margin: float = param(1.0, unit="units", doc="added to the circle radii (the thesis: 1)")
    state_weight: float = param(10.0, doc="weight on the slot error (the thesis: 10)")
    input_weight: float = param(
        1.0,
        doc="weight on the input, in the pre-run only (the thesis: 1)")
    preplan_offset: int = param(1, doc="1: the thesis code's pre-plan step, 0: its text's wording")
    eps: float = param(
        1e-6,
        doc="KKT tolerance an exact active-set answer must meet to be trusted")
    velocity_noise: float = param(
        THESIS_NOISE, unit="units/s",
        doc="half-width of the plant's velocity disturbance it reports")
    time_base: str = param(
        "thesis",
        doc="`thesis` (per-step v as the velocity reference) or `consistent` (the true velocity)")


class MpcThesisController(ThesisPlant, Controller):
    """The thesis' MPC with Algorithm 2.1 (see the module docstring)."""

    name = "mpc_thesis"
    command_kind = ACCELERATION
    dynamics = ("double_integrator",)
    Params = MpcThesisParams

    def validate_params(self) -> None:
        p = self.params
        check_integer(p, 1, "horizon")
        if p.time_base not in ("thesis", "consistent"):
            raise ParamError("time_base", f"must be thesis or consistent, got {p.time_base!r}")
        check_positive(p, "margin", "velocity_noise", allow_zero=True)
        check_positive(p, "state_weight", "input_weight", "eps")
        if p.preplan_offset not in (0, 1):
            raise ParamError("preplan_offset", "must be 0 or 1")
        self.constrained: bool | None = None  # decided by the pre-run

    def thesis_velocity_noise(self) -> float | None:
        if self.constrained is False:
            return 0.0
        return self.params.velocity_noise

    # ------------------------------------------------------------------ set-up
    def reset(self, setup: ControlSetup) -> None:
        self.model = setup.model
        self.dt = setup.model.dt
        self.n_steps = setup.n_steps
        self.obstacles = tuple(setup.obstacles)
        self.centers, radii = thesis_circles(self.obstacles, self.model.dim)
        self.raw_radii = radii
        self.radii = radii + self.params.margin
        h = self.params.horizon
        # reference table for steps 0..T+h (past the end: the platform's extension)
        scale = setup.time_unit if self.params.time_base == "thesis" else 1.0
        samples = [setup.preview(k) for k in range(self.n_steps + h + 1)]
        self.ref_table = stack_reference(
            np.stack([s.positions for s in samples]).astype(float),
            np.stack([s.velocities for s in samples]).astype(float) * scale)
        self.free = CondensedProblem(self.model, h, self.params.state_weight,
                                     self.params.input_weight, 0, soft=False)
        self.warm: dict[str, np.ndarray | None] = {"free": None, "hard": None, "soft": None}
        self.pre_positions: np.ndarray | None = None
        self.constrained = None
        if setup.initial_positions is not None:
            v0 = setup.initial_velocities
            self._prerun(np.asarray(setup.initial_positions, float),
                         np.zeros_like(setup.initial_positions) if v0 is None
                         else np.asarray(v0, float))

    def _window(self, k: int) -> np.ndarray:
        """References at steps k+1..k+h, stacked (2h, N d) (k <= n_steps - 1)."""
        h = self.params.horizon
        return self.ref_table[k + 1: k + h + 1].reshape(2 * h, -1)

    def _solve(self, kind: str, prob: CondensedProblem) -> StepSolution:
        res = prob.solve(self.warm[kind], self.params.eps)
        if res.trusted:
            self.warm[kind] = prob.shift_active(res.active)
        return res

    def _free_command(self, k: int, p: np.ndarray, v: np.ndarray) -> Command:
        """The unconstrained MPC's command at step k (braking if the QP is not trusted)."""
        t0 = time.perf_counter()
        self.free.set_state(p, v, self._window(k))
        sol = self._solve("free", self.free)
        st = time.perf_counter() - t0
        if sol.trusted:
            return self._command(self.free, sol, st, [sol.status], 0.0, sol.iterations,
                                 "unconstrained (pre-run collision-free)")
        return Command(u=braking_input(self.model, p, v), kind=ACCELERATION,
                       info=SolveInfo(status=FALLBACK, solver_status=sol.status,
                                      iterations=sol.iterations, solve_time=st,
                                      fallback=True, message="braking fallback: untrusted QP"))

    def _prerun(self, p0: np.ndarray, v0: np.ndarray) -> None:
        """Algorithm 2.1, step 1: the whole episode without obstacle rows, no noise."""
        A_axis, B_axis = self.model.A_axis, self.model.B_axis
        T = self.n_steps
        pos = np.empty((T + 1,) + p0.shape)
        vel = np.empty_like(pos)
        p, v = p0.copy(), v0.copy()
        pos[0], vel[0] = p, v
        commands = []
        for k in range(T):
            cmd = self._free_command(k, p, v)
            commands.append(cmd)
            u = cmd.u
            p, v = (A_axis[0, 0] * p + A_axis[0, 1] * v + B_axis[0, 0] * u,
                    A_axis[1, 0] * p + A_axis[1, 1] * v + B_axis[1, 0] * u)
            pos[k + 1], vel[k + 1] = p, v
        self.pre_positions = pos
        self.pre_velocities = vel
        self.pre_commands = commands
        self.warm["free"] = None  # a re-solve in the run starts cold again
        hit = False
        if len(self.raw_radii):
            dist = np.linalg.norm(pos[1:, :, None, :] - self.centers[None, None], axis=-1)
            hit = bool(np.any(dist < self.raw_radii[None, None, :]))
        self.constrained = hit
        if hit:
            args = (self.model, self.params.horizon, self.params.state_weight, 0.0,
                    len(self.radii))
            self.hard = CondensedProblem(*args, soft=False)
            self.soft = CondensedProblem(*args, soft=True)

    def _replay(self, k: int, p: np.ndarray, v: np.ndarray) -> Command | None:
        """The pre-run's command at step k if the observed state is the pre-run's (within
        REPLAY_TOLERANCE: the same QP up to rounding), else None."""
        if k >= len(self.pre_commands):
            return None
        if (np.abs(p - self.pre_positions[k]).max() > REPLAY_TOLERANCE
                or np.abs(v - self.pre_velocities[k]).max() > REPLAY_TOLERANCE):
            return None
        cmd = self.pre_commands[k]
        info = cmd.info
        return Command(u=cmd.u.copy(), kind=cmd.kind, info=SolveInfo(
            status=info.status, solver_status=info.solver_status, iterations=info.iterations,
            solve_time=info.solve_time, slack=info.slack, violation=info.violation,
            fallback=info.fallback,
            message=info.message + "; the pre-run's answer (state = pre-run state)"))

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
            # the thesis returns the pre-run itself; a disturbed state gets a real solve
            cmd = self._replay(obs.step, p, v)
            return cmd if cmd is not None else self._free_command(obs.step, p, v)
        t0 = time.perf_counter()
        n, b, active = self.thesis_rows(obs.step)
        ref = self._window(obs.step)
        statuses = []
        iters = 0
        for kind in ("hard", "soft"):
            prob: CondensedProblem = getattr(self, kind)
            free_p = prob.set_state(p, v, ref)
            prob.set_planes(n, b, active, free_p)
            sol = self._solve(kind, prob)
            statuses.append(sol.status)
            iters += sol.iterations
            if sol.trusted:
                slot0 = self._slot0_violation(obs.step, p)
                msg = "tangent planes from the pre-run" + (
                    f"; slot-0 row violated by {slot0:.3g}" if slot0 > SLOT0_TOLERANCE else "")
                return self._command(prob, sol, time.perf_counter() - t0, statuses, slot0,
                                     iters, msg)
        u = braking_input(self.model, p, v)
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=FALLBACK, solver_status=statuses[-1], iterations=iters,
            solve_time=time.perf_counter() - t0, fallback=True,
            message=f"braking fallback after: {', '.join(statuses)}"))

    def _command(self, prob: CondensedProblem, sol: StepSolution, solve_time: float,
                 statuses: list[str], slot0: float, iters: int, msg: str) -> Command:
        umax = self.model.max_input
        u = np.clip(prob.first_input(sol.x), -umax, umax)
        slack = float(prob.slacks(sol.x).max(initial=0.0))
        relaxed = slack > SLACK_TOLERANCE or slot0 > SLOT0_TOLERANCE
        # hard rows of the accepted QP (box, and the planes unless softened), recomputed
        viol = max(sol.violation, slot0)
        return Command(u=u, kind=ACCELERATION, info=SolveInfo(
            status=RELAXED if relaxed else SOLVED, solver_status=", ".join(statuses),
            iterations=iters, solve_time=solve_time,
            slack=slack if slack > SLACK_TOLERANCE else 0.0, violation=viol, message=msg))
