"""The weighted state graph of SPEC eq. 1, kept in step with a learned model.

Edge ``s -> s'`` exists when some action was seen to lead from ``s`` to ``s' != s`` (self-loops
are no edges); its cost is

    cost*(s, s') = cost(s, s') * (sum_a P(s'|s, a)) ** (-omega)

with ``cost(s, s')`` the smallest cost of the actions seen to join the pair, and the sum over
every action as eq. 2 defines it (untried actions contribute ``mu``).

The graph is stored reversed (row ``s'``, column ``s``) in CSR form, which is what one
multi-source Dijkstra from the goal set needs. It is updated incrementally: an edge's cost
depends only on the counts of its source state, so a sync recomputes only the states whose
``N(s, a)`` changed since the last sync and inserts only the edges first seen since. A cold
build is the same code with every state changed, so both give identical numbers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

# scipy is imported where it is used (and when a planner is made, so that the first plan,
# maybe inside a control tick, does not wait for it): a process that only reads the
# configuration (a driver checking the learners' names and parameters) does not load it
if TYPE_CHECKING:
    import scipy.sparse as sp

from controller.learning.model import (
    FloatArray,
    IntArray,
    TransitionModel,
    concatenated_ranges,
)


def edge_costs(
    model: TransitionModel,
    states: IntArray,
    *,
    omega: float,
    action_costs: FloatArray,
) -> tuple[IntArray, IntArray, FloatArray]:
    """Eq. 1 for every edge leaving ``states`` (sorted, unique): (source, target, cost*)."""
    rows = model.rows(states)
    keep = rows.state != rows.next_state
    s, s2, a, n = rows.state[keep], rows.next_state[keep], rows.action[keep], rows.n[keep]
    if s.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0, dtype=np.float64)
    visits = model.visits
    p = n / visits[s, a]
    # Rows are ordered by (state, next state, action): each edge is one contiguous group.
    pair = s * model.n_states + s2
    start = np.flatnonzero(np.r_[True, pair[1:] != pair[:-1]])
    source, target = s[start], s2[start]
    untried = model.n_actions - np.count_nonzero(visits[source], axis=1)
    total_p = np.add.reduceat(p, start) + model.mu * untried
    cheapest = np.minimum.reduceat(action_costs[a], start)
    if omega == 0.0:
        return source, target, cheapest
    return source, target, cheapest * total_p ** (-omega)


class EdgeChanges(NamedTuple):
    """The edges ``source -> target`` whose cost one :meth:`CostGraph.sync` changed, with the
    cost before (inf for a new edge) and after."""

    source: IntArray
    target: IntArray
    old: FloatArray
    new: FloatArray

    @classmethod
    def none(cls) -> EdgeChanges:
        """No change."""
        empty = np.zeros(0, dtype=np.int64)
        return cls(empty, empty, np.zeros(0), np.zeros(0))


class CostGraph:
    """Eq. 1 costs of a model's edges as a reversed CSR matrix, synced incrementally.

    Each row (a target state ``s'``) keeps spare slots after its edges: a spare slot is a
    self-loop of infinite cost, which Dijkstra never takes. New edges fill spare slots in
    place; only a row that runs out makes the layout be rebuilt (O(m), with 10% + 1 room),
    so a replan after an episode costs work proportional to what the episode changed.
    """

    SLACK = 0.1
    """Spare slots per row at a rebuild, as a fraction of its edges (plus one). Spare slots
    cost Dijkstra a little (it scans them); 0.1 measured faster replans than 0.25."""

    def __init__(self, n_states: int, n_actions: int, *, omega: float,
                 action_costs: npt.ArrayLike) -> None:
        if n_states >= 2**31 // 2:
            raise ValueError(f"n_states={n_states} is too large for int32 CSR indices")
        self.n_states = n_states
        self.omega = float(omega)
        self.action_costs = np.asarray(action_costs, dtype=np.float64)
        self._synced_visits: IntArray = np.zeros(n_states * n_actions, dtype=np.int64)
        self._indptr = np.zeros(n_states + 1, dtype=np.int32)
        self._used = np.zeros(n_states, dtype=np.int32)  # edges in each row; the rest spare
        self._columns = np.zeros(0, dtype=np.int32)
        self._costs: FloatArray = np.zeros(0, dtype=np.float64)
        self.last_changes = EdgeChanges.none()
        """The edges the last :meth:`sync` changed (what an incremental replan repairs)."""

    @property
    def n_edges(self) -> int:
        """Number of edges (distinct ordered pairs ``s != s'`` seen)."""
        return int(self._used.sum())

    @property
    def nbytes(self) -> int:
        """Bytes held by the graph's arrays (spare slots included)."""
        return sum(x.nbytes for x in (self._synced_visits, self._indptr, self._used,
                                      self._columns, self._costs))

    def sync(self, model: TransitionModel) -> IntArray:
        """Bring the costs up to date with ``model``; returns the states whose counts changed.

        Work is proportional to what changed since the last sync (plus one O(S * A) compare).
        """
        visits = model.visits.ravel()
        changed = np.flatnonzero(visits != self._synced_visits)
        self.last_changes = EdgeChanges.none()
        if changed.size == 0:
            return changed
        self._synced_visits[changed] = visits[changed]
        states = np.unique(changed // model.n_actions)
        source, target, cost = edge_costs(model, states, omega=self.omega,
                                          action_costs=self.action_costs)
        where = self._find(target, source)
        known = where >= 0
        old = np.full(cost.size, np.inf)
        old[known] = self._costs[where[known]]
        moved = old != cost
        self.last_changes = EdgeChanges(source[moved], target[moved], old[moved], cost[moved])
        self._costs[where[known]] = cost[known]
        if not known.all():
            self._insert(target[~known], source[~known], cost[~known])
        return states

    def out_edges(self, model: TransitionModel,
                  states: IntArray) -> tuple[IntArray, IntArray, FloatArray]:
        """Every edge leaving ``states`` (sorted, unique) as (source, target, cost*), sorted
        by source then target; the costs are the graph's own (the same computation on the same
        counts, as the graph is synced with ``model``)."""
        return edge_costs(model, states, omega=self.omega, action_costs=self.action_costs)

    def _find(self, rows: IntArray, columns: IntArray) -> IntArray:
        """Slot of each edge ``[row, column]``, or -1: a binary search in each sorted row."""
        start = self._indptr[rows].astype(np.int64)
        end = start + self._used[rows]
        lo, hi = start.copy(), end.copy()
        last = max(self._columns.size - 1, 0)
        while True:  # log2(largest row) rounds, each vectorised over all queries
            active = lo < hi
            if not active.any():
                break
            mid = (lo + hi) // 2
            right = active & (self._columns[np.minimum(mid, last)] < columns)
            lo = np.where(right, mid + 1, lo)
            hi = np.where(active & ~right, mid, hi)
        found = lo < end
        found[found] = self._columns[lo[found]] == columns[found]
        return np.where(found, lo, -1)

    def _insert(self, rows: IntArray, columns: IntArray, costs: FloatArray) -> None:
        """Add new edges into spare slots, or rebuild the layout if a row is full."""
        order = np.argsort(rows, kind="stable")
        rows, columns, costs = rows[order], columns[order], costs[order]
        first = np.r_[True, rows[1:] != rows[:-1]]
        rank = np.arange(rows.size) - np.maximum.accumulate(np.where(first, np.arange(rows.size),
                                                                     0))
        slots = self._indptr[rows].astype(np.int64) + self._used[rows] + rank
        if np.any(slots >= self._indptr[rows + 1]):
            self._rebuild(np.bincount(rows, minlength=self.n_states))
            slots = self._indptr[rows].astype(np.int64) + self._used[rows] + rank
        self._columns[slots] = columns
        self._costs[slots] = costs
        self._used += np.bincount(rows, minlength=self.n_states).astype(np.int32)
        # Keep each row sorted by column: Dijkstra's tie-breaking then depends only on the
        # edges, so an incremental graph and a cold build (e.g. after loading) plan alike.
        touched = rows[first]
        lengths = self._used[touched].astype(np.int64)
        slots = concatenated_ranges(self._indptr[touched].astype(np.int64), lengths)
        order = np.lexsort((self._columns[slots], np.repeat(touched, lengths)))
        self._columns[slots] = self._columns[slots[order]]
        self._costs[slots] = self._costs[slots[order]]

    def _rebuild(self, extra: IntArray) -> None:
        """Lay the rows out again with room for ``extra`` more edges each, plus slack."""
        need = self._used.astype(np.int64) + extra
        capacity = need + (need * self.SLACK).astype(np.int64) + 1
        indptr = np.zeros(self.n_states + 1, dtype=np.int64)
        np.cumsum(capacity, out=indptr[1:])
        if indptr[-1] >= 2**31:
            raise ValueError("graph too large for int32 CSR indices")
        columns = np.repeat(np.arange(self.n_states, dtype=np.int32), capacity)  # spare: self
        costs = np.full(int(indptr[-1]), np.inf)
        used = self._used.astype(np.int64)
        old = concatenated_ranges(self._indptr[:-1].astype(np.int64), used)
        new = concatenated_ranges(indptr[:-1], used)
        columns[new] = self._columns[old]
        costs[new] = self._costs[old]
        self._indptr, self._columns, self._costs = indptr.astype(np.int32), columns, costs

    def reversed_matrix(self) -> sp.csr_array:
        """The graph with edges reversed (``[s', s] = cost*(s, s')``) and its spare slots,
        sharing this object's arrays: read it before the next :meth:`sync`."""
        import scipy.sparse as sp  # where used (see the imports above)

        return sp.csr_array((self._costs, self._columns, self._indptr),
                            shape=(self.n_states, self.n_states))

    def compact_matrix(self) -> sp.csr_array:
        """The same edges without spare slots (a copy): the graph as Dijkstra alone sees it."""
        import scipy.sparse as sp  # where used (see the imports above)

        used = self._used.astype(np.int64)
        slots = concatenated_ranges(self._indptr[:-1].astype(np.int64), used)
        indptr = np.zeros(self.n_states + 1, dtype=np.int32)
        np.cumsum(used, out=indptr[1:])
        return sp.csr_array((self._costs[slots], self._columns[slots], indptr),
                            shape=(self.n_states, self.n_states))
