"""The hybrid automaton of the H-infinity formation paper, eq. (1), as data.

    HMAS = (Q, Sigma, D_q, E, (q0, x(0)))

Q: vertices, each with a formation shape A^q (desired relative positions
A_ij = o_j - o_i, o the slot offsets (N, d) from the formation centre); Sigma: event labels;
E: edges (q_from, label, q_to), each fired by a guard (:mod:`mjformation.formation.guards`);
q0: the initial vertex. Deterministic: no vertex has two outgoing edges with one label. A
vertex is kept for at least its dwell time (the paper's dwell-time assumption).

A vertex is ``base`` (the scenario's own formation), ``shape`` (one group of all agents, or a
split into groups) or ``dismissed`` (no shape, no agent active). A group g holds the agents
(n_g,) and slot offsets o_g (n_g, d) that include its centre offset. With its own centre path,
while the vertex is active its slots are

    c_g(tau) = s_g + path_g(tau),   slots_g = c_g(tau) + R (o_g - center_offset_g)

with tau [s] the time since the switch, R the alignment rotation (identity unless ``align``:
the turn by the reference heading about z) and s_g the group's slot centre at the switch (the
common centre + R center_offset) for a relative path, 0 for an absolute one. The supervisor
(:mod:`mjformation.formation.supervisor`) runs the automaton; the scenario section is read by
:mod:`mjformation.scenario.automaton`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mjformation.formation.guards import Guard
from mjformation.formation.reference import CentrePath

BASE, SHAPE, DISMISSED = "base", "shape", "dismissed"


@dataclass(frozen=True)
class Group:
    """One (sub-)group of a vertex: agents (n_g,), their slot offsets (n_g, d) including the
    group's centre offset, the assignment rule and the formation links between its slots;
    path: the group's own centre path while its vertex is active (None: the common one)."""

    agents: tuple[int, ...]
    slots: np.ndarray
    center_offset: np.ndarray
    assignment: str
    links: tuple[tuple[int, int], ...]
    path: GroupPath | None = None


@dataclass(frozen=True)
class GroupPath:
    """A sub-group's own centre path c_g(tau) = s_g + path(tau) (module docstring):
    ``path`` the reference kind's :class:`CentrePath` with tau [s] the time since the switch;
    ``relative``: the path starts at 0 and s_g is the group's slot centre at the switch (kinds
    with an omitted ``start``), else s_g = 0."""

    path: CentrePath
    relative: bool


@dataclass(frozen=True)
class Vertex:
    """A discrete state q: kind ``base`` (the scenario's formation), ``shape`` or
    ``dismissed``; groups (one for a single shape, several for a split); align; dwell [s]
    before the next switch; transition_time [s] to blend into this vertex."""

    name: str
    kind: str
    groups: tuple[Group, ...]
    align: bool
    dwell: float
    transition_time: float

    @property
    def split(self) -> bool:
        return len(self.groups) > 1


@dataclass(frozen=True)
class Edge:
    """(source, label, target) with the guard that fires it (None: only :meth:`fire`)."""

    source: str
    label: str
    target: str
    guard: Guard | None
    key: str


@dataclass(frozen=True)
class Automaton:
    """Q (``vertices``), Sigma (``labels``), E (``edges``) and q0 (``initial``) of eq. (1);
    dwell, transition_time [s]: the defaults of the vertices; n_agents N, dim d; file: the
    scenario it was read from (for errors)."""

    vertices: Mapping[str, Vertex]
    edges: tuple[Edge, ...]
    labels: tuple[str, ...]
    initial: str
    dwell: float
    transition_time: float
    n_agents: int
    dim: int
    file: str = "<scenario>"

    def outgoing(self, vertex: str) -> tuple[Edge, ...]:
        return tuple(e for e in self.edges if e.source == vertex)


def shape_links(slots: np.ndarray, tol: float = 0.05) -> tuple[tuple[int, int], ...]:
    """Formation links between slots (n, d) for drawing: pairs no farther apart than
    (1 + tol) times the largest nearest-neighbour distance (square: the sides; circle: the
    ring; line: consecutive; grid: the 4-neighbours)."""
    n = len(slots)
    if n < 2:
        return ()
    d = np.linalg.norm(slots[:, None] - slots[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    limit = (1.0 + tol) * d.min(1).max()
    i, j = np.nonzero(np.triu(d <= limit, 1))
    return tuple((int(a), int(b)) for a, b in zip(i, j, strict=True))
