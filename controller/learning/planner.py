"""Stochastic shortest paths on the learned model (SPEC eqs. 1 and 3): the paper's planner.

One multi-source Dijkstra from the goal set over the reversed eq. 1 graph
(``scipy.sparse.csgraph.dijkstra``, a binary heap in C: ``O((m + n) log n)``) gives every state
its successor on its cheapest path to a goal. Then eq. 3: each hop ``s_k -> s_k+1`` uses the
action with the largest ``P(s_k+1|s_k, a)`` (ties: lowest index) and
``Vssp(s_1, a_1) = prod_k P(s_k+1|s_k, a_k)``, computed for all states at once by pointer
jumping along the successor tree (``O(n log depth)``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.sparse.csgraph import dijkstra

from controller.learning.graph import CostGraph
from controller.learning.model import FloatArray, IntArray, TransitionModel


class Plan:
    """Every state's stochastic shortest path to the goal set, frozen at planning time.

    Arrays (length ``n_states``): ``successor`` (next state on the path, -1 at goals and where
    no path exists), ``first_action`` (eq. 3's action for the first hop, -1 likewise),
    ``costs`` (eq. 1 path cost; 0 at goals, inf without a path) and ``values`` (eq. 3's
    ``Vssp(s, first_action[s])``, in [0, 1]; 0 at goals and without a path).
    """

    def __init__(self, successor: IntArray, first_action: IntArray, costs: FloatArray,
                 values: FloatArray) -> None:
        self.successor = successor
        self.first_action = first_action
        self.costs = costs
        self.values = values
        for array in (successor, first_action, costs, values):
            array.flags.writeable = False

    @classmethod
    def empty(cls, n_states: int) -> Plan:
        """The plan before any goal is known: no paths, every Vssp 0."""
        none = np.full(n_states, -1, dtype=np.int64)
        return cls(none, none.copy(), np.full(n_states, np.inf), np.zeros(n_states))

    @property
    def n_states(self) -> int:
        """Number of states the plan covers."""
        return self.successor.size

    def path(self, s: int) -> list[int]:
        """States from ``s`` to its goal, both included; ``[s]`` at a goal, ``[]`` if none."""
        if not np.isfinite(self.costs[s]):
            return []
        states = [int(s)]
        while self.successor[states[-1]] >= 0:
            states.append(int(self.successor[states[-1]]))
        return states

    def actions(self, s: int) -> list[int]:
        """The eq. 3 action of each hop of :meth:`path` (one fewer than the states)."""
        return [int(self.first_action[state]) for state in self.path(s)[:-1]]

    def cost(self, s: int) -> float:
        """Eq. 1 cost of the path from ``s`` (0 at a goal, inf when no path)."""
        return float(self.costs[s])

    def value(self, s: int, a: int) -> float:
        """``Vssp(s, a)`` of eq. 3: the path's probability for its first action, else 0."""
        return float(self.values[s]) if a == self.first_action[s] else 0.0

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The plan's arrays, for saving an agent."""
        return {"plan_successor": self.successor, "plan_first_action": self.first_action,
                "plan_costs": self.costs, "plan_values": self.values}

    @classmethod
    def from_arrays(cls, n_states: int, n_actions: int,
                    arrays: dict[str, np.ndarray]) -> Plan:
        """Rebuild a saved plan, checking shapes, dtypes and ranges."""
        successor = np.asarray(arrays["plan_successor"])
        first_action = np.asarray(arrays["plan_first_action"])
        costs = np.asarray(arrays["plan_costs"])
        values = np.asarray(arrays["plan_values"])
        for name, array, dtype in (("successor", successor, np.int64),
                                   ("first_action", first_action, np.int64),
                                   ("costs", costs, np.float64),
                                   ("values", values, np.float64)):
            if array.dtype != dtype or array.shape != (n_states,):
                raise ValueError(f"plan {name} must be {np.dtype(dtype)} of shape ({n_states},)")
        if (successor.min() < -1 or successor.max() >= n_states or first_action.min() < -1
                or first_action.max() >= n_actions or values.min() < 0 or values.max() > 1):
            raise ValueError("plan arrays out of range")
        return cls(successor.copy(), first_action.copy(), costs.copy(), values.copy())


def _path_products(successor: IntArray, factor: FloatArray) -> FloatArray:
    """``prod`` of ``factor`` along each state's successor chain, its root included.

    Roots (``successor == -1``) must have factor 0 or 1, so that multiplying by a root more
    than once changes nothing. Pointer jumping: after round ``k`` every state holds the
    product over its next ``2**k`` hops, so a tree of depth ``d`` takes ``log2(d)`` rounds.
    """
    pointer = np.where(successor >= 0, successor, np.arange(successor.size))
    product = factor.copy()
    while True:
        jumped = pointer[pointer]
        if np.array_equal(jumped, pointer):
            return product
        product = product * product[pointer]
        pointer = jumped


class SSPPlanner:
    """Plans on a model with the paper's Dijkstra SSP.

    Between plans it keeps the eq. 1 graph and each state's eq. 3 hop (action and probability
    toward its successor), and recomputes both only where the model or the successor changed:
    a replan costs one Dijkstra plus work proportional to what the last episode changed.
    """

    def __init__(self, n_states: int, n_actions: int, *, omega: float,
                 action_costs: npt.ArrayLike) -> None:
        self.graph = CostGraph(n_states, n_actions, omega=omega, action_costs=action_costs)
        self._hop_target = np.full(n_states, -1, dtype=np.int64)
        self._hop_action = np.full(n_states, -1, dtype=np.int64)
        self._hop_p = np.zeros(n_states)

    def plan(self, model: TransitionModel, goals: npt.ArrayLike) -> Plan:
        """Every state's stochastic shortest path to ``goals`` under ``model``."""
        goals = np.unique(np.asarray(goals, dtype=np.int64))
        if goals.size == 0:
            return Plan.empty(model.n_states)
        changed = self.graph.sync(model)
        costs, predecessor, _ = dijkstra(self.graph.reversed_matrix(), directed=True,
                                         indices=goals, min_only=True, return_predecessors=True)
        # In the reversed graph a state's predecessor is its successor on the forward path.
        successor = np.where(predecessor >= 0, predecessor, -1).astype(np.int64)
        self._update_hops(model, successor, changed)
        hop_p = np.where(successor >= 0, self._hop_p, 0.0)
        hop_p[goals] = 1.0
        values = _path_products(successor, hop_p)
        values[goals] = 0.0
        first_action = np.where(successor >= 0, self._hop_action, -1)
        return Plan(successor, first_action, costs, values)

    def _update_hops(self, model: TransitionModel, successor: IntArray,
                     changed: IntArray) -> None:
        """Eq. 3's per-hop action for states whose successor or counts changed."""
        stale = successor != self._hop_target
        stale[changed] = True
        stale &= successor >= 0
        states = np.flatnonzero(stale)
        self._hop_target[states] = successor[states]
        self._hop_action[states], self._hop_p[states] = model.best_actions(
            states, successor[states])
