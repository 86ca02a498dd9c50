"""Reference motion of the formation centre, and the slots that ride on it.

Time: the reference is defined in reference time ``tau = t / time_unit`` (t in seconds). The
thesis trajectories are sequences indexed by thesis step ``s = 1, 2, ...`` with
``c[1] = start`` and ``c[s+1] = c[s] + v[s]``; reference time tau = s - 1, and between integer
tau the centre moves linearly with velocity v[floor(tau) + 1] per unit of tau (so the samples
at integer tau are exactly the thesis' c[s]). Past ``length`` steps the last velocity is held
(the thesis' ``p += v`` extension).

Slots: slot k sits at ``c(tau) + offsets[k]``; agent i holds slot ``perm[(i + shift(tau)) % N]``
where ``perm`` is the assignment at t = 0 (identity for ``index``) and ``shift`` is the thesis'
shifting-wave slot shift. Velocities in a :class:`RefSample` are true time derivatives in
[units/s] (= dc/dtau / time_unit).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mjformation.core.errors import ScenarioError
from mjformation.core.types import RefSample
from mjformation.core.validation import (
    as_bool,
    as_integer,
    as_mapping,
    as_number,
    as_vector,
)
from mjformation.formation.shapes import nearest_assignment, offsets

# Per kind: allowed params and their defaults. Vectors default to the scene dimension.
REFERENCE_PARAMS: dict[str, dict[str, Any]] = {
    "straight": {"start": None, "velocity": None, "length": 200},
    "wave": {"start": None, "forward": 0.2, "amplitude": 0.6, "half_period": 20.0,
             "length": 200},
    "shifting_wave": {"start": None, "forward": 0.2, "amplitudes": [0.6, 0.4, 0.6, 0.4, 0.6],
                      "block": 40, "shift_blocks": [[1, 39, 1], [40, 79, 0], [80, 119, 1],
                                                    [120, 159, 0], [160, 100000, 1]],
                      "length": 200},
    "waypoints": {"points": None, "speed": 0.2, "loop": False},
    "helix": {"start": None, "radius": 5.0, "pitch": 4.0, "period": 100.0, "forward": 0.0},
    "static": {"position": None},
}


class StepSequence:
    """c(tau) from a per-step velocity table v[s], s = 1..S (row s-1 of ``v``), held past S."""

    def __init__(self, start: np.ndarray, v: np.ndarray):
        self.v = np.asarray(v, float)  # (S, d)
        self.start = np.asarray(start, float)
        self.c = np.vstack([self.start, self.start + np.cumsum(self.v, axis=0)])  # c at tau=0..S

    def many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised over tau (K,): (pos (K, d), dc/dtau (K, d), zeros (K, d))."""
        s = len(self.v)
        k = np.maximum(np.floor(tau + 1e-9).astype(int), 0)
        inside = k < s
        kk = np.minimum(k, s - 1)
        base = np.where(inside[:, None], self.c[kk], self.c[s])
        vel = np.where(inside[:, None], self.v[kk], self.v[-1])
        frac = np.where(inside, tau - k, tau - s)[:, None]
        return base + frac * vel, vel, np.zeros_like(vel)

    def __call__(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        k = int(np.floor(tau + 1e-9))
        k = max(k, 0)
        s = len(self.v)
        if k < s:
            return self.c[k] + (tau - k) * self.v[k], self.v[k].copy()
        return self.c[s] + (tau - s) * self.v[-1], self.v[-1].copy()


@dataclass(frozen=True)
class CentrePath:
    """c(tau) -> (position (d,), dc/dtau (d,), d2c/dtau2 (d,)); ``many`` is the same over a
    (K,) array of tau (optional; a loop over ``func`` otherwise)."""

    func: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]
    many: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.many is not None:
            return self.many(tau)
        out = [self.func(float(t)) for t in tau]
        return tuple(np.array([o[i] for o in out]) for i in range(3))


def _vec(value: Any, dim: int, default: float = 0.0) -> np.ndarray:
    if value is None:
        return np.full(dim, default)
    arr = np.zeros(dim)
    v = np.asarray(value, float).ravel()
    arr[: min(dim, len(v))] = v[:dim]
    return arr


def _planar(dim: int, x: float, y: float) -> np.ndarray:
    out = np.zeros(dim)
    out[0], out[1] = x, y
    return out


def thesis_wave_velocity(forward: float, amplitudes: np.ndarray, half_period: float,
                         length: int, dim: int) -> np.ndarray:
    """(length, d) thesis velocities v[s] = (forward, A[s] sin(s pi / half_period))."""
    s = np.arange(1, length + 1)
    v = np.zeros((length, dim))
    v[:, 0] = forward
    v[:, 1] = amplitudes * np.sin(s * np.pi / half_period)
    return v


def make_centre_path(kind: str, p: Mapping[str, Any], dim: int) -> CentrePath:
    """The centre path c(tau) of reference ``kind`` with params ``p`` (already defaulted)."""
    start = _vec(p.get("start"), dim)
    if kind in ("straight", "wave", "shifting_wave"):
        n = int(p["length"])
        if kind == "straight":
            vel = _vec(p["velocity"], dim) if p["velocity"] is not None else _planar(dim, .2, .2)
            table = np.tile(vel, (n, 1))
        elif kind == "wave":
            table = thesis_wave_velocity(p["forward"], np.full(n, p["amplitude"]),
                                         p["half_period"], n, dim)
        else:
            amps = np.asarray(p["amplitudes"], float)
            block = int(p["block"])
            s = np.arange(1, n + 1)
            a = amps[np.minimum((s - 1) // block, len(amps) - 1)]
            table = thesis_wave_velocity(p["forward"], a, 20.0, n, dim)
        seq = StepSequence(start, table)

        def step_func(tau: float):
            pos, vel = seq(tau)
            return pos, vel, np.zeros(dim)

        return CentrePath(step_func, seq.many)
    if kind == "waypoints":
        pts = np.asarray(p["points"], float)
        if p.get("loop"):
            pts = np.vstack([pts, pts[:1]])
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        speed = float(p["speed"])
        total = cum[-1]

        def wp_func(tau: float):
            s = speed * tau
            if p.get("loop") and total > 0:
                s = s % total
            if s >= total:  # hold the last waypoint
                return pts[-1].copy(), np.zeros(dim), np.zeros(dim)
            i = int(np.searchsorted(cum, s, side="right") - 1)
            i = min(max(i, 0), len(seg) - 1)
            u = seg[i] / max(seg_len[i], 1e-12)
            return pts[i] + (s - cum[i]) * u, speed * u, np.zeros(dim)

        return CentrePath(wp_func)
    if kind == "helix":
        r, pitch, period, fwd = (float(p[k]) for k in ("radius", "pitch", "period", "forward"))
        w = 2.0 * np.pi / period

        def helix_func(tau: float):
            pos = start + np.array([r * np.cos(w * tau) - r + fwd * tau, r * np.sin(w * tau),
                                    pitch * tau / period])[:dim]
            vel = np.array([-r * w * np.sin(w * tau) + fwd, r * w * np.cos(w * tau),
                            pitch / period])[:dim]
            acc = np.array([-r * w * w * np.cos(w * tau), -r * w * w * np.sin(w * tau), 0.0])[:dim]
            return pos, vel, acc

        return CentrePath(helix_func)
    if kind == "static":
        pos = _vec(p.get("position"), dim)
        return CentrePath(lambda tau: (pos.copy(), np.zeros(dim), np.zeros(dim)))
    raise ValueError(f"unknown reference kind {kind!r}")


def slot_shift_function(kind: str, p: Mapping[str, Any]) -> Callable[[np.ndarray], np.ndarray]:
    """shift(tau (K,)) -> (K,) int: the thesis' shifting-wave slot shift (0 for other kinds)."""
    if kind != "shifting_wave":
        return lambda tau: np.zeros(np.shape(tau), dtype=int)
    blocks = [(int(a), int(b), int(s)) for a, b, s in p["shift_blocks"]]

    def shift(tau: np.ndarray) -> np.ndarray:
        step = np.floor(np.asarray(tau) + 1e-9).astype(int) + 1  # thesis step s = tau + 1
        out = np.zeros(step.shape, dtype=int)
        for a, b, s in reversed(blocks):  # first matching block wins
            out = np.where((a <= step) & (step <= b), s, out)
        return out

    return shift


def defaulted_params(kind: str, raw: Mapping[str, Any], dim: int, file: str | None = None,
                     key: str = "reference") -> dict[str, Any]:
    """The params of reference ``kind`` with the defaults of :data:`REFERENCE_PARAMS` filled
    in, each checked (ScenarioError at ``key.<param>``); vectors have d = dim components."""
    if kind not in REFERENCE_PARAMS:
        raise ScenarioError(f"unknown reference kind; choose one of {', '.join(REFERENCE_PARAMS)}",
                            file, f"{key}.kind", kind)
    out = {**REFERENCE_PARAMS[kind], **as_mapping(raw, tuple(REFERENCE_PARAMS[kind]), file, key)}
    if kind == "waypoints":
        pts = out["points"]
        if not isinstance(pts, (list, tuple)) or len(pts) < 2:
            raise ScenarioError(f"waypoints need at least 2 points of dimension {dim}", file,
                                f"{key}.points", pts)
        for m, pt in enumerate(pts):
            as_vector(pt, dim, file, f"{key}.points.{m}")
    for k, low, strict in (("length", 1, False), ("block", 1, False), ("period", 0, True),
                           ("half_period", 0, True), ("speed", 0, True), ("radius", 0, True),
                           ("forward", None, False), ("amplitude", None, False),
                           ("pitch", None, False)):
        if k not in out:
            continue
        v = as_integer(out[k], file, f"{key}.{k}", low=low) if k in ("length", "block") else \
            as_number(out[k], file, f"{key}.{k}", low=low, strict=strict)
        if isinstance(out[k], str):  # YAML 1.1 reads 1e-3 as a string
            out[k] = v
    for k in ("start", "velocity", "position"):
        if out.get(k) is not None:
            as_vector(out[k], dim, file, f"{key}.{k}")
    if "amplitudes" in out:
        a = out["amplitudes"]
        if not isinstance(a, (list, tuple)) or not a:
            raise ScenarioError("must be a non-empty list of numbers", file,
                                f"{key}.amplitudes", a)
        for m, x in enumerate(a):
            as_number(x, file, f"{key}.amplitudes.{m}")
    if "shift_blocks" in out:
        b = out["shift_blocks"]
        ok = isinstance(b, (list, tuple)) and all(
            isinstance(r, (list, tuple)) and len(r) == 3
            and all(isinstance(x, int) and not isinstance(x, bool) for x in r) and r[0] <= r[1]
            for r in b)
        if not ok:
            raise ScenarioError("must be a list of [first_step, last_step, shift] integer "
                                "triples", file, f"{key}.shift_blocks", b)
    if "loop" in out:
        as_bool(out["loop"], file, f"{key}.loop")
    return out


class Reference:
    """Slots over time: ``sample(t) -> RefSample`` for the (N, d) formation.

    Args:
        path: the centre path c(tau); time_unit: seconds per unit of tau;
        slot_offsets: (N, d) offsets of slot k from the centre; shift: tau (K,) -> slot shift
        (K,); perm: (N,) base assignment (agent i holds slot perm[i] when the shift is 0).

    ``at_step(k, dt)`` serves control steps from a table computed vectorised once (and grown
    when a predictive controller previews past it), so the loop and the MPC preview cost an
    index, not an evaluation.
    """

    def __init__(self, path: CentrePath, time_unit: float, slot_offsets: np.ndarray,
                 shift: Callable[[np.ndarray], np.ndarray], perm: np.ndarray | None = None):
        self.path = path
        self.time_unit = float(time_unit)
        self.slot_offsets = np.asarray(slot_offsets, float)
        self.n = len(self.slot_offsets)
        self.shift = shift
        self.perm = np.arange(self.n) if perm is None else np.asarray(perm, int)
        self._table_dt: float | None = None
        self._table: list[RefSample] = []

    def sample_many(self, times: np.ndarray) -> list[RefSample]:
        """RefSamples at the times (K,) [s], computed vectorised."""
        tau = np.asarray(times, float) / self.time_unit
        c, dc, ddc = self.path.evaluate(tau)
        shift = self.shift(tau)
        idx = self.perm[(np.arange(self.n)[None, :] + shift[:, None]) % self.n]
        offs = self.slot_offsets[idx]  # (K, N, d)
        vel_c = dc / self.time_unit
        acc_c = ddc / self.time_unit**2
        pos = c[:, None, :] + offs
        shape = offs.shape
        # real (K, N, d) arrays, not broadcast views: per-step arithmetic on stride-0 views is
        # several times slower, and these are read in every control step
        vel = np.ascontiguousarray(np.broadcast_to(vel_c[:, None, :], shape))
        acc = np.ascontiguousarray(np.broadcast_to(acc_c[:, None, :], shape))
        return [RefSample(positions=pos[k], velocities=vel[k], accelerations=acc[k],
                          centre=c[k], centre_velocity=vel_c[k], offsets=offs[k])
                for k in range(len(tau))]

    def sample(self, t: float) -> RefSample:
        return self.sample_many(np.array([t]))[0]

    def at_step(self, k: int, dt: float) -> RefSample:
        """The reference at control step k (t = k dt), from the step table."""
        if dt != self._table_dt:
            self._table_dt, self._table = dt, []
        if k >= len(self._table):
            n = max(k + 1, 2 * len(self._table), 256)
            start = len(self._table)
            self._table += self.sample_many(np.arange(start, n) * dt)
        return self._table[k]


def make_reference(scenario, initial_positions: np.ndarray | None = None) -> Reference:
    """The scenario's reference. ``initial_positions`` (N, d) are needed for ``nearest``."""
    dim, n = scenario.agents.dim, scenario.agents.count
    params = defaulted_params(scenario.reference.kind, scenario.reference.params, dim,
                              scenario.source)
    path = make_centre_path(scenario.reference.kind, params, dim)
    slot_offsets = offsets(scenario.formation, n, dim)
    perm = None
    if scenario.formation.assignment == "nearest" and initial_positions is not None:
        c0 = path.func(0.0)[0]
        perm = nearest_assignment(np.asarray(initial_positions), c0 + slot_offsets)
    return Reference(path, scenario.reference.time_unit, slot_offsets,
                     slot_shift_function(scenario.reference.kind, params), perm)
