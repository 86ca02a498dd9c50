"""Coupling (communication) matrices J(t) of the H-infinity formation model, eqs. (2)-(3).

J is symmetric with J_ij = J_ji >= 0 for linked agents and 0 otherwise, and
J_ii = -sum_{j != i} J_ij (eq. 3), so that

    sum_j J_ij(t) x_j = sum_{j != i} J_ij(t) (x_j - x_i)        (a consensus term).

A graph gives its links at time t for the agent positions x (N, d) as :class:`Links` (pairs
i < j with weights >= 0; a link may carry weight 0, it still says who talks to whom, which the
controller uses when the formation term is restricted to communicating pairs). Kinds, as
written in a scenario's ``hinf.coupling`` (a mapping, or just the kind name):

* ``none``: no links.
* ``ring``: i -- i+1 (mod N), ``weight`` (paper's J1: weight 0.3, diagonal -0.6).
* ``complete``: every pair, ``weight`` (paper's J2: weight 0.3, diagonal -0.9).
* ``explicit``: ``matrix`` (N, N), symmetric, off-diagonal >= 0; its diagonal is either all
  zero (filled by eq. 3) or must equal -(row sums).
* ``range``: agents closer than ``range`` [units]; optional ``k``: only the k nearest within
  the range (symmetrised with "or"); ``break_range`` >= range: an existing link breaks only
  beyond break_range (hysteresis); ``failure``: every link is down independently with this
  probability at each call (imperfect wireless, seeded by ``seed``). Found with a k-d tree.
* ``knn``: ``range`` with ``k`` required (``range`` defaults to infinity).
* ``switching``: ``graphs`` (a list of graph specs) visited in turn, switching at the
  increasing ``switch_times`` [s] (cycling through the list) or every ``period`` [s].
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from mjformation.core.errors import ScenarioError
from mjformation.core.validation import (
    MISSING,
    as_integer,
    as_mapping,
    as_number,
    is_number,
    key_path,
)

KINDS = ("none", "ring", "complete", "explicit", "range", "knn", "switching")

_KEYS: dict[str, set[str]] = {
    "none": set(),
    "ring": {"weight"},
    "complete": {"weight"},
    "explicit": {"matrix"},
    "range": {"range", "k", "weight", "break_range", "failure", "seed"},
    "knn": {"range", "k", "weight", "break_range", "failure", "seed"},
    "switching": {"graphs", "switch_times", "period"},
}

DEFAULT_WEIGHT = 0.3  # the paper's example J1, J2


class GraphSpecError(ValueError):
    """A bad graph spec; ``path`` is the key path inside the spec (e.g. ``graphs.1.weight``)."""

    def __init__(self, path: str, message: str):
        self.path = path
        super().__init__(f"{path}: {message}" if path else message)


@dataclass(frozen=True)
class Links:
    """Undirected links: i (P,), j (P,) agent indices with i < j, w (P,) weights >= 0."""

    i: np.ndarray
    j: np.ndarray
    w: np.ndarray

    @property
    def count(self) -> int:
        return len(self.i)

    def dense(self, n: int) -> np.ndarray:
        """(N, N) symmetric weight matrix with zero diagonal."""
        W = np.zeros((n, n))
        W[self.i, self.j] = self.w
        W[self.j, self.i] = self.w
        return W

    def pairs(self) -> list[tuple[int, int]]:
        return [(int(a), int(b)) for a, b in zip(self.i, self.j, strict=True)]


def empty_links() -> Links:
    return Links(np.zeros(0, int), np.zeros(0, int), np.zeros(0))


def coupling_matrix(W: np.ndarray) -> np.ndarray:
    """J (N, N) of eq. (3) from off-diagonal weights W: J = W - diag(W 1)."""
    W = np.array(W, float)
    np.fill_diagonal(W, 0.0)
    return W - np.diag(W.sum(1))


class CouplingGraph(ABC):
    """J(t) for N agents; :meth:`links` at (t, positions), :meth:`matrix` the full J."""

    n: int

    @abstractmethod
    def links(self, t: float, positions: np.ndarray | None = None) -> Links:
        """The links at time t [s] for positions (N, d) (ignored by position-free graphs)."""

    def matrix(self, t: float, positions: np.ndarray | None = None) -> np.ndarray:
        """J(t) (N, N) with the diagonal of eq. (3)."""
        return coupling_matrix(self.links(t, positions).dense(self.n))

    def max_degree(self) -> int | None:
        """An upper bound on any agent's number of links (None: depends on the positions)."""
        return None

    def max_weighted_degree(self) -> float | None:
        """An upper bound on max_i sum_j J_ij (None: unknown before the run)."""
        return None

    @property
    def needs_positions(self) -> bool:
        return False

    def reset(self) -> None:  # noqa: B027 - a no-op for the stateless graphs
        """Forget state (hysteresis, random stream) before a run."""


class StaticGraph(CouplingGraph):
    """A fixed weighted graph (none, ring, complete, explicit)."""

    def __init__(self, W: np.ndarray):
        W = np.asarray(W, float)
        self.n = len(W)
        i, j = np.nonzero(np.triu(W > 0, 1))
        self._links = Links(i, j, W[i, j])

    def links(self, t: float, positions: np.ndarray | None = None) -> Links:
        return self._links

    def max_degree(self) -> int:
        if not self._links.count:
            return 0
        return int(np.bincount(np.concatenate([self._links.i, self._links.j]),
                               minlength=self.n).max())

    def max_weighted_degree(self) -> float:
        return float(self._links.dense(self.n).sum(1).max()) if self.n else 0.0


class RangeGraph(CouplingGraph):
    """Links between agents closer than ``range``, optionally only the ``k`` nearest ones.

    An existing link survives up to ``break_range`` (>= range); each link is independently
    down with probability ``failure`` at each call. weight: J_ij of every live link.
    """

    def __init__(self, n: int, range_: float = np.inf, k: int | None = None,
                 weight: float = DEFAULT_WEIGHT, break_range: float | None = None,
                 failure: float = 0.0, seed: int = 0):
        self.n = n
        self.range = float(range_)
        self.k = k
        self.weight = float(weight)
        self.break_range = float(break_range) if break_range is not None else self.range
        self.failure = float(failure)
        self.seed = int(seed)
        self.reset()

    @property
    def needs_positions(self) -> bool:
        return True

    def reset(self) -> None:
        self._prev = np.zeros(0, np.int64)  # keys i * N + j of the live links
        self._rng = np.random.default_rng([self.seed, 7])

    def max_degree(self) -> int | None:
        return None if self.k is None else min(self.n - 1, 2 * self.k)

    def _candidates(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pairs (i < j) within break_range (or the k nearest ones) and their distances."""
        n = len(x)
        if self.k is None:
            tree = cKDTree(x)
            r = self.break_range
            pairs = tree.query_pairs(r, output_type="ndarray") if np.isfinite(r) else \
                np.array(np.triu_indices(n, 1)).T
            i, j = pairs[:, 0], pairs[:, 1]
        else:
            kk = min(self.k + 1, n)
            tree = cKDTree(x)
            ub = self.break_range if np.isfinite(self.break_range) else np.inf
            dist, idx = tree.query(x, k=kk, distance_upper_bound=ub)
            dist, idx = dist.reshape(n, kk)[:, 1:], idx.reshape(n, kk)[:, 1:]
            rows = np.repeat(np.arange(n), kk - 1)
            cols = idx.ravel()
            ok = cols < n  # missing neighbours come back as index n
            a, b = rows[ok], cols[ok]
            i, j = np.minimum(a, b), np.maximum(a, b)
            keys = np.unique(i.astype(np.int64) * n + j)
            i, j = keys // n, keys % n
        d = np.linalg.norm(x[j] - x[i], axis=1)
        return i.astype(int), j.astype(int), d

    def links(self, t: float, positions: np.ndarray | None = None) -> Links:
        if positions is None:
            raise ValueError("a range graph needs the agent positions")
        x = np.asarray(positions, float)
        n = len(x)
        if n < 2:
            return empty_links()
        i, j, d = self._candidates(x)
        keys = i.astype(np.int64) * n + j
        keep = d < self.range
        if self.break_range > self.range and len(self._prev):
            keep |= np.isin(keys, self._prev, assume_unique=False)
        i, j, keys = i[keep], j[keep], keys[keep]
        self._prev = keys
        if self.failure > 0 and len(i):
            up = self._rng.random(len(i)) >= self.failure
            i, j = i[up], j[up]
        return Links(i, j, np.full(len(i), self.weight))


class SwitchingGraph(CouplingGraph):
    """Visits ``graphs`` in turn: graph m % M on [t_m, t_{m+1}) with t_0 = 0."""

    def __init__(self, graphs: Sequence[CouplingGraph], switch_times: Sequence[float] = (),
                 period: float | None = None):
        self.graphs = list(graphs)
        self.n = self.graphs[0].n
        self.switch_times = np.asarray(switch_times, float)
        self.period = period

    def index(self, t: float) -> int:
        """Which graph is active at time t [s]."""
        if self.period:
            m = int(np.floor(t / self.period + 1e-12))
        else:
            m = int(np.searchsorted(self.switch_times, t, side="right"))
        return m % len(self.graphs)

    @property
    def needs_positions(self) -> bool:
        return any(g.needs_positions for g in self.graphs)

    def links(self, t: float, positions: np.ndarray | None = None) -> Links:
        return self.graphs[self.index(t)].links(t, positions)

    def max_degree(self) -> int | None:
        ds = [g.max_degree() for g in self.graphs]
        return None if any(d is None for d in ds) else max(ds)

    def max_weighted_degree(self) -> float | None:
        ds = [g.max_weighted_degree() for g in self.graphs]
        return None if any(d is None for d in ds) else max(ds)

    def reset(self) -> None:
        for g in self.graphs:
            g.reset()


# ----------------------------------------------------------------------------- specs
@contextmanager
def _as_spec_error():
    """The shared input checks (:mod:`mjformation.core.validation`) raise ScenarioError; a
    graph spec is checked before its file is known, so report its key path and value."""
    try:
        yield
    except ScenarioError as exc:
        got = "" if exc.value is MISSING else f", got {exc.value!r}"
        raise GraphSpecError(exc.key or "", f"{exc.reason}{got}") from None


def _spec(raw: Any, path: str) -> dict[str, Any]:
    if raw is None:
        return {"kind": "none"}
    if isinstance(raw, str):
        return {"kind": raw}
    if not isinstance(raw, Mapping):
        raise GraphSpecError(path, f"a graph is a kind name or a mapping with a kind, got {raw!r}")
    kind = raw.get("kind")
    if kind not in KINDS:
        raise GraphSpecError(key_path(path, "kind"),
                             f"unknown graph kind {kind!r}; choose one of {', '.join(KINDS)}")
    with _as_spec_error():
        return as_mapping(raw, tuple(_KEYS[kind]) + ("kind",), None, path)


def _number(spec: Mapping, key: str, path: str, default: Any, low: float = 0.0,
            strict: bool = False, integer: bool = False) -> Any:
    v = spec.get(key, default)
    if v is None:
        return None
    with _as_spec_error():
        if integer:
            return as_integer(v, None, key_path(path, key), low=int(low))
        if is_number(v) and v == np.inf:  # unbounded (a knn graph's default range)
            return float(v)
        return as_number(v, None, key_path(path, key), low=low, strict=strict)


def check_graph_spec(raw: Any, path: str = "") -> None:
    """Validate a graph spec without knowing N (GraphSpecError naming the key path)."""
    spec = _spec(raw, path)
    kind = spec["kind"]
    if kind in ("ring", "complete"):
        _number(spec, "weight", path, DEFAULT_WEIGHT)
    elif kind == "explicit":
        _matrix(spec.get("matrix"), key_path(path, "matrix"), None)
    elif kind in ("range", "knn"):
        r = _number(spec, "range", path, np.inf if kind == "knn" else None, strict=True)
        if r is None:
            raise GraphSpecError(key_path(path, "range"), "a range graph needs range")
        k = _number(spec, "k", path, None, low=1, integer=True)
        if kind == "knn" and k is None:
            raise GraphSpecError(key_path(path, "k"), "a knn graph needs k")
        _number(spec, "weight", path, DEFAULT_WEIGHT)
        br = _number(spec, "break_range", path, None, strict=True)
        if br is not None and br < r:
            raise GraphSpecError(key_path(path, "break_range"),
                                 f"must be >= range ({r})")
        f = _number(spec, "failure", path, 0.0)
        if f >= 1.0:
            raise GraphSpecError(key_path(path, "failure"), "must be < 1")
        _number(spec, "seed", path, 0, integer=True)
    elif kind == "switching":
        graphs = spec.get("graphs")
        gp = key_path(path, "graphs")
        if not isinstance(graphs, (list, tuple)) or not graphs:
            raise GraphSpecError(gp, "a switching graph needs a non-empty list of graphs")
        for m, g in enumerate(graphs):
            if isinstance(g, Mapping) and g.get("kind") == "switching":
                raise GraphSpecError(f"{gp}.{m}.kind", "switching graphs do not nest")
            check_graph_spec(g, f"{gp}.{m}")
        has_t, has_p = "switch_times" in spec, "period" in spec
        if has_t == has_p:
            raise GraphSpecError(path or "switching", "give exactly one of switch_times, period")
        if has_p:
            _number(spec, "period", path, None, strict=True)
        else:
            ts = spec["switch_times"]
            tp = key_path(path, "switch_times")
            if not isinstance(ts, (list, tuple)) or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in ts):
                raise GraphSpecError(tp, "must be a list of times [s]")
            if np.any(np.diff(np.asarray(ts, float)) <= 0) or (len(ts) and ts[0] <= 0):
                raise GraphSpecError(tp, "must be positive and strictly increasing")


def _matrix(raw: Any, path: str, n: int | None) -> np.ndarray:
    try:
        M = np.asarray(raw, float)
    except (TypeError, ValueError):
        raise GraphSpecError(path, "must be a square matrix of numbers") from None
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] < 1:
        raise GraphSpecError(path, f"must be a square matrix, got shape {M.shape}")
    if n is not None and M.shape[0] != n:
        raise GraphSpecError(path, f"must be {n} x {n} (agents.count), got {M.shape[0]}")
    if not np.all(np.isfinite(M)):
        raise GraphSpecError(path, "must be finite")
    if not np.allclose(M, M.T, atol=1e-12):
        raise GraphSpecError(path, "must be symmetric (J_ij = J_ji)")
    off = M - np.diag(np.diag(M))
    if np.any(off < 0):
        raise GraphSpecError(path, "off-diagonal entries must be >= 0")
    diag = np.diag(M)
    if np.any(diag != 0) and not np.allclose(diag, -off.sum(1), atol=1e-9):
        raise GraphSpecError(path, "the diagonal must be all zero or J_ii = -sum_{j!=i} J_ij "
                                   "(eq. 3)")
    return off


def make_graph(raw: Any, n: int, path: str = "") -> CouplingGraph:
    """The graph of spec ``raw`` for N agents (GraphSpecError naming the key path)."""
    check_graph_spec(raw, path)
    spec = _spec(raw, path)
    kind = spec["kind"]
    if kind == "none":
        return StaticGraph(np.zeros((n, n)))
    if kind == "ring":
        w = float(spec.get("weight", DEFAULT_WEIGHT))
        W = np.zeros((n, n))
        if n > 1:
            i = np.arange(n)
            W[i, (i + 1) % n] = w
            W[(i + 1) % n, i] = w
            np.fill_diagonal(W, 0.0)
        return StaticGraph(W)
    if kind == "complete":
        w = float(spec.get("weight", DEFAULT_WEIGHT))
        return StaticGraph(w * (1.0 - np.eye(n)))
    if kind == "explicit":
        return StaticGraph(_matrix(spec["matrix"], key_path(path, "matrix"), n))
    if kind in ("range", "knn"):
        k = spec.get("k")
        return RangeGraph(n, float(spec.get("range", np.inf)), int(k) if k is not None else None,
                          float(spec.get("weight", DEFAULT_WEIGHT)), spec.get("break_range"),
                          float(spec.get("failure", 0.0)), int(spec.get("seed", 0)))
    gp = key_path(path, "graphs")
    graphs = [make_graph(g, n, f"{gp}.{m}") for m, g in enumerate(spec["graphs"])]
    return SwitchingGraph(graphs, spec.get("switch_times", ()), spec.get("period"))


def paper_matrices(n: int = 4, weight: float = DEFAULT_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """The paper's J1 (ring, diagonal -2w) and J2 (complete, diagonal -(N-1)w) of example 1."""
    return make_graph("ring", n).matrix(0.0) * (weight / DEFAULT_WEIGHT), \
        make_graph("complete", n).matrix(0.0) * (weight / DEFAULT_WEIGHT)
