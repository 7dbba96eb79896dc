"""Every state's cheapest path to the goal set on the eq. 1 graph, kept up to date between plans.

A cold plan is one multi-source ``scipy.sparse.csgraph.dijkstra`` from the goals over the
reversed graph (SPEC section 1). After an episode only a few edge costs change, so a replan
repairs the previous answer instead (a dynamic shortest-path update in the style of Ramalingam
and Reps' DynamicSWSF-FP):

1. *Increases* (an edge's cost went up, a goal was dropped): the states whose path used the
   edge, and everything whose path runs through them (their subtree in the successor tree),
   lose their distance; each takes the best offer of its edges into unaffected states.
2. *Decreases* (an edge got cheaper or appeared, a goal was added) offer a shorter distance to
   the edge's source.
3. A Dijkstra seeded with those offers (Python ``heapq``) settles the changed states; a
   distance is only ever lowered by ``d(s') + cost*(s, s')``, the very float sum scipy forms.

The distances are the unique fixed point of ``d(s) = min_s' d(s') + cost*(s, s')`` (0 at goals,
float sums as written), so they equal a cold Dijkstra's bit for bit. Each state's successor is
then chosen by a rule of the distances alone, so that the plan depends on the graph only and
never on how it was computed: among the ``s'`` with ``d(s') + cost*(s, s') == d(s)`` the one
nearest the goal (least ``d(s')``), ties to the highest state index. That is the choice scipy's
Fibonacci heap made in every tie measured (over 25,000 ties on grids and random graphs, and
every replan of an ``approach`` run): a cold plan keeps scipy's predecessors and only checks
the rule (O(m), vectorised).

The repair runs in Python, about a microsecond per edge it scans against tens of nanoseconds
per edge for scipy, so it gives up and plans cold when it would scan more than
:data:`REPAIR_BUDGET` of the graph's edges (measured by ``sspql bench planning``).
"""

from __future__ import annotations

import heapq
from typing import TYPE_CHECKING, Protocol

import numpy as np

# scipy is imported where it is used (and when a planner is made, so that the first plan,
# maybe inside a control tick, does not wait for it): a process that only reads the
# configuration (a driver checking the learners' names and parameters) does not load it
if TYPE_CHECKING:
    import scipy.sparse as sp

from controller.learning.graph import EdgeChanges
from controller.learning.model import (
    FloatArray,
    IntArray,
    TransitionModel,
    concatenated_ranges,
)

REPAIR_BUDGET = 0.02
"""Edges a repair may scan, as a fraction of a cold Dijkstra's work (the graph's slots plus its
states), before a cold plan replaces it.

At 1e5 states a repair that ran to the end cost as much CPU as a cold plan at about 4-6% scanned
(random and grid models, 2026-12-16); a repair that gives up has spent its budget for nothing,
so the budget sits below the break-even: giving up then costs at most ~1.3x a cold plan."""

CHUNK = 1 << 17
"""Graph rows checked per block when a cold plan checks the successor rule (bounds memory)."""


class PathGraph(Protocol):
    """What the paths need of a graph (:class:`controller.learning.graph.CostGraph`)."""

    def reversed_matrix(self) -> sp.csr_array:
        """Edge ``s -> s'`` of cost ``c`` as ``[s', s] = c``; rows sorted by column."""
        ...

    def out_edges(self, model: TransitionModel,
                  states: IntArray) -> tuple[IntArray, IntArray, FloatArray]:
        """(source, target, cost) of every edge leaving ``states``, by source then target."""
        ...


class GoalPaths:
    """Distances to the goal set and successors on the cheapest paths (``-1``: goal or none).

    ``distance`` and ``successor`` (length ``n_states``) are updated in place by
    :meth:`update`; copy them to keep a snapshot. ``incremental`` says whether the last update
    was a repair (True) or a cold plan, ``scanned`` how many graph slots its repair scanned
    (up to where it gave up, if it did).
    """

    def __init__(self, n_states: int) -> None:
        import scipy.sparse.csgraph  # noqa: F401 - loaded with the planner, not at its first plan

        self.distance: FloatArray = np.full(n_states, np.inf)
        self.successor: IntArray = np.full(n_states, -1, dtype=np.int64)
        self.incremental = False
        self.scanned = 0
        self._goals = np.zeros(n_states, dtype=bool)
        self._planned = False

    def update(self, graph: PathGraph, model: TransitionModel, goals: IntArray,
               changes: EdgeChanges) -> None:
        """Bring the paths up to date with ``graph`` (just synced with ``model``; ``changes``
        what that sync changed) and ``goals`` (sorted, unique, not empty)."""
        is_goal = np.zeros(self._goals.size, dtype=bool)
        is_goal[goals] = True
        matrix = graph.reversed_matrix()
        budget = int(REPAIR_BUDGET * (matrix.indices.size + is_goal.size))
        self.scanned = 0
        self.incremental = (self._planned and changes.source.size <= budget
                            and self._repair(matrix, graph, model, is_goal, changes, budget))
        if not self.incremental:
            self._cold(matrix, graph, model, goals)
        self._goals = is_goal
        self._planned = True

    # ------------------------------------------------------------------------ cold plan

    def _cold(self, matrix: sp.csr_array, graph: PathGraph, model: TransitionModel,
              goals: IntArray) -> None:
        from scipy.sparse.csgraph import dijkstra  # where used (see the imports above)

        distance, predecessor, _ = dijkstra(matrix, directed=True, indices=goals,
                                            min_only=True, return_predecessors=True)
        self.distance = distance
        self.successor = np.where(predecessor >= 0, predecessor, -1).astype(np.int64)
        self._choose(graph, model, self._off_rule(matrix.indptr, matrix.indices, matrix.data))

    def _off_rule(self, indptr: IntArray, columns: IntArray, costs: FloatArray) -> IntArray:
        """States with a better successor by the rule than the one they have (scipy's)."""
        d, successor = self.distance, self.successor
        off = []
        for first in range(0, d.size, CHUNK):  # CHUNK rows at a time: bounded temporaries
            last = min(first + CHUNK, d.size)
            lo, hi = int(indptr[first]), int(indptr[last])
            t = np.repeat(np.arange(first, last, dtype=np.int64), np.diff(indptr[first:last + 1]))
            s = columns[lo:hi]
            tight = (d[t] + costs[lo:hi] == d[s]) & (successor[s] >= 0)
            t, s = t[tight], s[tight]
            chosen = successor[s]
            better = (d[t] < d[chosen]) | ((d[t] == d[chosen]) & (t > chosen))
            off.append(s[better])
        return np.unique(np.concatenate(off)) if off else np.zeros(0, dtype=np.int64)

    # ------------------------------------------------------------------------ repair

    def _repair(self, matrix: sp.csr_array, graph: PathGraph, model: TransitionModel,
                is_goal: np.ndarray, changes: EdgeChanges, budget: int) -> bool:
        """Repair the paths in place; False (paths undefined) if it would exceed ``budget``."""
        indptr, columns, costs = matrix.indptr, matrix.indices, matrix.data
        d, successor = self.distance, self.successor
        # Memoryviews: element access from Python several times faster than numpy's.
        d_at, successor_at, indptr_at = d.data, successor.data, indptr.data
        columns_at, costs_at = columns.data, costs.data
        before: dict[int, float] = {}  # distance of every state touched, before the update

        # 1. Increases: the subtrees hanging from raised tree edges and dropped goals.
        up = changes.new > changes.old
        raised = changes.source[up][successor[changes.source[up]] == changes.target[up]]
        roots = np.union1d(raised, np.flatnonzero(self._goals & ~is_goal))
        affected = np.zeros(d.size, dtype=bool)
        affected[roots] = True
        affected_at = affected.data
        stack, work = roots.tolist(), 0
        while stack:
            x = stack.pop()
            a, b = indptr_at[x], indptr_at[x + 1]
            work += b - a
            self.scanned = work
            if work > budget:
                return False
            for y in columns_at[a:b]:
                if successor_at[y] == x and not affected_at[y]:
                    affected_at[y] = True
                    stack.append(y)
        heap: list[tuple[float, int]] = []
        lost = np.flatnonzero(affected)
        if lost.size:
            before.update(zip(lost.tolist(), d[lost].tolist(), strict=True))
            d[lost] = np.inf
            source, target, cost = graph.out_edges(model, lost)
            keep = ~affected[target]
            self._offer(heap, before, source[keep], d[target[keep]] + cost[keep])

        # 2. Decreases: new goals, cheaper or new edges.
        new_goals = np.flatnonzero(is_goal & ~self._goals)
        self._offer(heap, before, new_goals, np.zeros(new_goals.size))
        down = changes.new < changes.old
        self._offer(heap, before, changes.source[down],
                    d[changes.target[down]] + changes.new[down])

        # 3. Settle: Dijkstra from the offers, relaxing into any state it improves.
        while heap:
            value, x = heapq.heappop(heap)
            if value != d_at[x]:
                continue  # superseded by a lower offer
            a, b = indptr_at[x], indptr_at[x + 1]
            work += b - a
            self.scanned = work
            if work > budget:
                return False
            for y, w in zip(columns_at[a:b], costs_at[a:b], strict=True):
                offer = value + w
                if offer < d_at[y]:
                    if y not in before:
                        before[y] = d_at[y]
                    d_at[y] = offer
                    heapq.heappush(heap, (offer, y))

        # 4. Successors wherever a distance, an edge cost or the goal set changed.
        touched = np.fromiter(before, dtype=np.int64, count=len(before))
        moved = touched[d[touched] != np.fromiter(before.values(), dtype=np.float64,
                                                  count=len(before))]
        lengths = (indptr[moved + 1] - indptr[moved]).astype(np.int64)
        upstream = columns[concatenated_ranges(indptr[moved].astype(np.int64), lengths)]
        self._choose(graph, model, np.unique(np.concatenate(
            [moved, upstream, changes.source, roots, new_goals])))
        return True

    def _offer(self, heap: list[tuple[float, int]], before: dict[int, float],
               states: IntArray, offers: FloatArray) -> None:
        """Lower each state's distance to its offer where that is lower, and queue it."""
        d = self.distance.data
        better = offers < self.distance[states]
        for s, offer in zip(states[better].tolist(), offers[better].tolist(), strict=True):
            if offer < d[s]:  # a state may get several offers
                if s not in before:
                    before[s] = d[s]
                d[s] = offer
                heapq.heappush(heap, (offer, s))

    # ------------------------------------------------------------------------ successors

    def _choose(self, graph: PathGraph, model: TransitionModel, states: IntArray) -> None:
        """Set the successor of ``states`` (sorted, unique) by the rule of the module doc."""
        if states.size == 0:
            return
        d = self.distance
        source, target, cost = graph.out_edges(model, states)
        tight = np.isfinite(d[source]) & (d[target] + cost == d[source])
        source, target = source[tight], target[tight]
        order = np.lexsort((-target, d[target], source))
        source, target = source[order], target[order]
        first = np.r_[True, source[1:] != source[:-1]] if source.size else np.zeros(0, bool)
        self.successor[states] = -1
        self.successor[source[first]] = target[first]
