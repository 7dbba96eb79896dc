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

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from controller.learning.model import FloatArray, IntArray, TransitionModel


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


class CostGraph:
    """Eq. 1 costs of a model's edges as a reversed CSR matrix, synced incrementally."""

    def __init__(self, n_states: int, n_actions: int, *, omega: float,
                 action_costs: npt.ArrayLike) -> None:
        self.n_states = n_states
        self.omega = float(omega)
        self.action_costs = np.asarray(action_costs, dtype=np.float64)
        self._synced_visits: IntArray = np.zeros(n_states * n_actions, dtype=np.int64)
        self._keys: IntArray = np.zeros(0, dtype=np.int64)  # s' * S + s, sorted
        self._costs: FloatArray = np.zeros(0, dtype=np.float64)
        self._columns = np.zeros(0, dtype=np.int32)
        self._indptr: IntArray = np.zeros(n_states + 1, dtype=np.int64)

    @property
    def n_edges(self) -> int:
        """Number of edges (distinct ordered pairs ``s != s'`` seen)."""
        return self._keys.size

    @property
    def nbytes(self) -> int:
        """Bytes held by the graph's arrays."""
        return sum(x.nbytes for x in (self._synced_visits, self._keys, self._costs,
                                      self._columns, self._indptr))

    def sync(self, model: TransitionModel) -> IntArray:
        """Bring the costs up to date with ``model``; returns the states whose counts changed.

        Work is proportional to what changed since the last sync (plus one O(S * A) compare).
        """
        visits = model.visits.ravel()
        changed = np.flatnonzero(visits != self._synced_visits)
        if changed.size == 0:
            return changed
        self._synced_visits[changed] = visits[changed]
        states = np.unique(changed // model.n_actions)
        source, target, cost = edge_costs(model, states, omega=self.omega,
                                          action_costs=self.action_costs)
        keys = target * self.n_states + source
        where = np.searchsorted(self._keys, keys)
        known = where < self._keys.size
        known[known] = self._keys[where[known]] == keys[known]
        self._costs[where[known]] = cost[known]
        if not known.all():
            self._insert(keys[~known], cost[~known])
        return states

    def _insert(self, keys: IntArray, costs: FloatArray) -> None:
        order = np.argsort(keys)
        keys, costs = keys[order], costs[order]
        where = np.searchsorted(self._keys, keys)
        self._keys = np.insert(self._keys, where, keys)
        self._costs = np.insert(self._costs, where, costs)
        self._columns = np.insert(self._columns, where, (keys % self.n_states).astype(np.int32))
        per_row = np.bincount(keys // self.n_states, minlength=self.n_states)
        self._indptr[1:] += np.cumsum(per_row)

    def reversed_matrix(self) -> sp.csr_array:
        """The graph with edges reversed (``[s', s] = cost*(s, s')``), sharing this object's
        arrays: read it before the next :meth:`sync`."""
        return sp.csr_array((self._costs, self._columns, self._indptr),
                            shape=(self.n_states, self.n_states))
