"""The H-infinity formation paper's measures of a run (Xue, Yao, Wang, section III and V).

With X_ij = x_j - x_i and the desired relative positions A_ij = slot_j - slot_i (the slots of
the current hybrid mode; ``slot = centre + offset``, so A_ij = offset_j - offset_i):

* formation error of the plots (Fig. 4, 7):  e(t) = sum_{i<j} ( |X_ij| - |A_ij| )   (signed);
* disagreement, eq. (12):                    Phi(X) = (1/N) sum_{i<j} |X_ij - A_ij|^2;
* H-infinity performance index, eq. (13) (the left side, plotted in Fig. 5):

      I = int_0^T Phi dt  /  D,
      D = alpha (1/N) sum_{i=1..N} sum_{j=1..N} |X_ij(0) - A_ij(0)|^2
          + beta (1/N) sum_i ||w_i||_2^2,        ||w_i||_2^2 = int_0^T |w_i(t)|^2 dt,

  ||.||_2 being the L2[0, inf) norm over time of the paper's "w_i in L2[0, inf)" (the run
  length T stands for inf). Which signal is w_i (``disturbance``):

  - ``exogenous`` (default): the obstacles' field per unit coefficient, without the cut-off,
    along the agents' path: w_i = sum_l hat_w_il with hat_w_il = (x_i - s_l)/|x_i - s_l|^3
    (eq. 25 with rho_il = 1 units^3/s for every l; for bulky obstacles the surface integral
    (26) of that unit charge), evaluated at the positions the run visited. Eq. (25) reads
    w_i = sum_l rho_il hat_w_il, and (24) makes rho_il (rho inside delta, 0 outside) the
    *coefficient*: rho and delta are the reaction (Remark III.2: "intensity and range of
    reaction"), C_i rho_il the input weight, hat_w the disturbance;
  - ``applied``: the obstacle-avoiding function as the controller applied it (before C),
    w_i = sum_l rho_il hat_w_il. Then I is the ratio of output to input energy of the closed
    loop, homogeneous of degree 0 in rho for a linear(ised) loop: it cannot grow with rho
    except through how rho changes the path.

  The OCR of (13) shows "(1/N) sum_i sum_j" on the initial-error term (all ordered pairs,
  = 2 Phi(X(0))) and an illegible coefficient on the disturbance term; the proof's
  completing-the-square step shows a "/N" on the w-term, so both carry 1/N here. alpha [s] and
  beta [s^2] make the units agree: int Phi dt is in [units^2 s], the initial term in [units^2],
  w and hat_w (a velocity for C = 1 and the unit charge) in [units/s], so int |w|^2 dt is in
  [units^2/s]. Both default to 1 (see docs/hinf.md). DF2 holds with attenuation gamma when
  I < gamma.
* DF1 (no obstacles): the formation is asymptotically stable, X_ij -> A_ij; checked on a
  finite run as Phi(T) <= tol Phi(0) and Phi staying below tol Phi(0) after a settling time.

Only pairs whose agents both hold the shape (``active``) count; N is the number of agents.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def _active_pairs(active: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """(T, P) weights 1/0 of the pairs i < j with both agents active."""
    T, n = shape
    i, j = _pairs(n)
    if active is None:
        return np.ones((T, len(i)))
    a = np.asarray(active, bool).reshape(T, n)
    return (a[:, i] & a[:, j]).astype(float)


def _relative(positions: np.ndarray, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X (T, P, d), A (T, P, d)) over pairs i < j from positions and slots (T, N, d)."""
    p = np.asarray(positions, float)
    r = np.asarray(desired, float)
    if p.ndim == 2:
        p, r = p[None], r[None]
    i, j = _pairs(p.shape[1])
    return p[:, j] - p[:, i], r[:, j] - r[:, i]


def formation_error(positions: np.ndarray, desired: np.ndarray,
                    active: np.ndarray | None = None) -> np.ndarray:
    """e(t) (T,) = sum_{i<j} (|X_ij| - |A_ij|) of the paper's plots.

    positions, desired: (T, N, d) agents and slots (or offsets: only differences matter).
    """
    X, A = _relative(positions, desired)
    m = _active_pairs(active, X.shape[:1] + (np.asarray(positions).shape[-2],))
    return ((np.linalg.norm(X, axis=-1) - np.linalg.norm(A, axis=-1)) * m).sum(-1)


def disagreement(positions: np.ndarray, desired: np.ndarray,
                 active: np.ndarray | None = None) -> np.ndarray:
    """Phi(X) (T,) of eq. (12): (1/N) sum_{i<j} |X_ij - A_ij|^2."""
    X, A = _relative(positions, desired)
    n = np.asarray(positions).shape[-2]
    m = _active_pairs(active, (X.shape[0], n))
    return (((X - A) ** 2).sum(-1) * m).sum(-1) / n


def hinf_index(t: np.ndarray, phi_series: np.ndarray, w_sq: np.ndarray | None, dt: float,
               n_agents: int, alpha: float = 1.0, beta: float = 1.0) -> dict[str, float]:
    """The left side of eq. (13) and its parts.

    t: (T+1,) times [s]; phi_series: (T+1,) Phi(X(t)); w_sq: (T,) sum_i |w_i|^2 at each control
    step (held over the step, as the command is), None for no obstacles; dt [s].
    Returns phi_integral (trapezoid), initial_term = alpha (1/N) sum_{i,j} |X_ij(0) - A_ij|^2
    = 2 alpha Phi(0), disturbance_term = beta (1/N) sum_k w_sq[k] dt, denominator, index.
    """
    t = np.asarray(t, float)
    ph = np.asarray(phi_series, float)
    integral = float(np.trapezoid(ph, t)) if len(t) > 1 else 0.0
    initial = float(alpha * 2.0 * ph[0]) if len(ph) else 0.0
    energy = float(np.sum(w_sq) * dt) if w_sq is not None and len(w_sq) else 0.0
    disturbance = float(beta * energy / n_agents)
    den = initial + disturbance
    return {"phi_integral": integral, "initial_term": initial, "w_energy": energy,
            "disturbance_term": disturbance, "denominator": den,
            "index": integral / den if den > 0 else float("nan")}


def index_series(t: np.ndarray, phi_series: np.ndarray, w_sq: np.ndarray | None, dt: float,
                 n_agents: int, alpha: float = 1.0, beta: float = 1.0) -> np.ndarray:
    """I(t) (T+1,): the index (13) with the integrals taken up to t (the curves of Fig. 5)."""
    t = np.asarray(t, float)
    ph = np.asarray(phi_series, float)
    num = np.concatenate([[0.0], np.cumsum(0.5 * (ph[1:] + ph[:-1]) * np.diff(t))])
    w = np.zeros(len(t))
    if w_sq is not None and len(w_sq):
        w[1:] = np.cumsum(np.asarray(w_sq, float)[: len(t) - 1]) * dt
    den = alpha * 2.0 * ph[0] + beta * w / n_agents
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def df1_check(t: np.ndarray, phi_series: np.ndarray, tol: float = 0.01) -> dict[str, Any]:
    """DF1 on a finite run, relative to the run's peak disagreement Phi_peak = max_t Phi(t)
    (Phi(0) for a start far from the formation; for a start already assembled, the peak the
    run itself caused, so the ratio never divides by a round-off-sized Phi(0)):
    converged = Phi(T) <= tol Phi_peak; settling_time = first time after which Phi stays
    <= tol Phi_peak (None if never); final_ratio = Phi(T) / Phi_peak (0 if Phi never left 0)."""
    t = np.asarray(t, float)
    ph = np.asarray(phi_series, float)
    if not len(ph):
        return {"converged": False, "final_ratio": None, "settling_time": None, "tol": tol}
    peak = float(ph.max())
    if peak <= 0.0:
        return {"converged": True, "final_ratio": 0.0, "settling_time": float(t[0]),
                "tol": tol}
    ratio = ph / peak
    above = np.nonzero(ratio > tol)[0]
    if not len(above):
        settle = float(t[0])
    elif above[-1] == len(ph) - 1:
        settle = None
    else:
        settle = float(t[above[-1] + 1])
    return {"converged": bool(ratio[-1] <= tol), "final_ratio": float(ratio[-1]),
            "settling_time": settle, "tol": tol}


DISTURBANCES = ("exogenous", "applied")


def hinf_metrics(trajectory: Any, stats: Mapping[str, Any] | None = None, *,
                 alpha: float = 1.0, beta: float = 1.0, df1_tol: float = 0.01,
                 disturbance: str = "exogenous") -> dict[str, Any]:
    """The paper's metrics of a run, as ``{"hinf": {...}, "hinf_index": I, "rho_min": ...}``
    for metrics.json (the two top-level keys are the columns campaign tables and sweeps read).

    trajectory: a :class:`~mjformation.core.trajectory.Trajectory` (t, positions, ref_positions,
    active, dt); stats: the controller's :meth:`HinfController.stats` plus, for the exogenous
    reading, ``w_unit_sq`` (T,) = sum_i |hat_w_i|^2 per step; None: no obstacles (the
    disturbance terms are 0). ``disturbance`` picks the reading of w in (13) that ``index``
    reports (``exogenous`` or ``applied``, see the module docstring); both are returned as
    ``index_exogenous`` and ``index_applied`` with their terms.
    """
    if disturbance not in DISTURBANCES:
        raise ValueError(f"disturbance must be one of {DISTURBANCES}, got {disturbance!r}")
    t = np.asarray(trajectory.t, float)
    pos = np.asarray(trajectory.positions, float)
    ref = np.asarray(trajectory.ref_positions, float)
    active = getattr(trajectory, "active", None)
    n = pos.shape[1]
    ph = disagreement(pos, ref, active)
    e = formation_error(pos, ref, active)
    dt = float(trajectory.dt)

    def series(key: str) -> np.ndarray | None:
        if stats is None or stats.get(key) is None:
            return None
        return np.asarray(stats[key], float)[: max(len(t) - 1, 0)]

    applied = hinf_index(t, ph, series("w_sq"), dt, n, alpha, beta)
    exo = hinf_index(t, ph, series("w_unit_sq"), dt, n, alpha, beta)
    if stats is not None and stats.get("w_sq") is not None and stats.get("w_unit_sq") is None \
            and np.any(series("w_sq")):
        exo = {k: float("nan") for k in exo}  # obstacles were felt but the unit field is missing
    chosen = exo if disturbance == "exogenous" else applied
    out: dict[str, Any] = {
        "index": _json(chosen["index"]),
        "index_reading": disturbance,
        "index_exogenous": _json(exo["index"]),
        "index_applied": _json(applied["index"]),
        "index_terms": {
            "phi_integral": _json(applied["phi_integral"]),
            "initial_term": _json(applied["initial_term"]),
            "w_energy": _json(applied["w_energy"]),
            "w_unit_energy": _json(exo["w_energy"]),
            "disturbance_term": _json(chosen["disturbance_term"]),
            "denominator": _json(chosen["denominator"]),
        },
        "index_weights": {"alpha_s": alpha, "beta_s2": beta},
        "disagreement": {"initial": float(ph[0]), "final": float(ph[-1]),
                         "max": float(ph.max())},
        "paper_formation_error": {"initial": float(e[0]), "final": float(e[-1]),
                                  "max_abs": float(np.abs(e).max())},
        "df1": df1_check(t, ph, df1_tol),
    }
    if stats is not None:
        for k in ("rho_min", "rho_min_last", "phi_max", "w_max", "saturated_steps"):
            if k in stats:
                out[k] = _json(stats[k])
    top: dict[str, Any] = {"hinf": out, "hinf_index": out["index"]}
    if out.get("rho_min") is not None:
        top["rho_min"] = out["rho_min"]
    return top


def _json(v: Any) -> Any:
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    return v
