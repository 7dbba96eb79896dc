"""Stochastic shortest paths on the learned model (SPEC eqs. 1 and 3): the paper's planner.

One multi-source Dijkstra from the goal set over the reversed eq. 1 graph
(``scipy.sparse.csgraph.dijkstra``, a binary heap in C: ``O((m + n) log n)``) gives every state
its successor on its cheapest path to a goal (a replan after few changes repairs the last
plan's paths instead, with the same answer: :mod:`controller.learning.paths`). Then eq. 3:
each hop ``s_k -> s_k+1`` uses the action with the largest ``P(s_k+1|s_k, a)`` (ties: lowest
index) and ``Vssp(s_1, a_1) = prod_k P(s_k+1|s_k, a_k)``,
evaluated on demand (see :class:`Plan`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from controller.learning.graph import CostGraph
from controller.learning.model import FloatArray, IntArray, TransitionModel
from controller.learning.paths import GoalPaths


class Plan:
    """Every state's stochastic shortest path to the goal set, frozen at planning time.

    Arrays (length ``n_states``, read-only): ``successor`` (next state on the path, -1 at goals
    and where no path exists), ``first_action`` (eq. 3's action for the first hop, -1
    likewise), ``costs`` (the path's cost; 0 at goals, inf without a path) and ``hop_p``
    (``P(successor | s, first_action)``, the first hop's factor of eq. 3).

    ``Vssp`` (eq. 3) is the product of ``hop_p`` along the path, computed on demand with a memo
    (``V(s) = hop_p(s) * V(successor(s))``, 1 at a goal): a replan costs nothing for the
    states the robot never visits, and every way of asking gives the same floats.
    """

    def __init__(self, successor: IntArray, first_action: IntArray, costs: FloatArray,
                 hop_p: FloatArray) -> None:
        self.successor = successor
        self.first_action = first_action
        self.costs = costs
        self.hop_p = hop_p
        for array in (successor, first_action, costs, hop_p):
            array.flags.writeable = False
        self._reach: FloatArray | None = None  # memo of the path products, NaN = unknown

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
        """Cost of the path from ``s`` (0 at a goal, inf when no path)."""
        return float(self.costs[s])

    def value(self, s: int, a: int) -> float:
        """``Vssp(s, a)`` of eq. 3: the path's probability for its first action, else 0."""
        if a != self.first_action[s] or a < 0:
            return 0.0
        return self._path_probability(int(s))

    @property
    def values(self) -> FloatArray:
        """``Vssp(s, first_action[s])`` of every state (0 at goals and without a path)."""
        return np.array([self.value(s, int(a)) for s, a in enumerate(self.first_action)])

    def _path_probability(self, s: int) -> float:
        if self._reach is None:
            self._reach = np.full(self.n_states, np.nan)
        reach = self._reach
        chain = []
        while np.isnan(reach[s]):
            after = int(self.successor[s])
            if after < 0:
                reach[s] = 1.0 if np.isfinite(self.costs[s]) else 0.0
                break
            chain.append(s)
            s = after
        for state in reversed(chain):
            reach[state] = self.hop_p[state] * reach[self.successor[state]]
        return float(reach[chain[0]]) if chain else float(reach[s])

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The plan's arrays, for saving an agent."""
        return {"plan_successor": self.successor, "plan_first_action": self.first_action,
                "plan_costs": self.costs, "plan_hop_p": self.hop_p}

    @classmethod
    def from_arrays(cls, n_states: int, n_actions: int,
                    arrays: dict[str, np.ndarray]) -> Plan:
        """Rebuild a saved plan, checking shapes, dtypes and ranges."""
        checked = []
        for name, dtype in (("successor", np.int64), ("first_action", np.int64),
                            ("costs", np.float64), ("hop_p", np.float64)):
            array = np.asarray(arrays[f"plan_{name}"])
            if array.dtype != dtype or array.shape != (n_states,):
                raise ValueError(f"plan {name} must be {np.dtype(dtype)} of shape ({n_states},)")
            checked.append(array.copy())
        successor, first_action, costs, hop_p = checked
        if (successor.min() < -1 or successor.max() >= n_states or first_action.min() < -1
                or first_action.max() >= n_actions or hop_p.min() < 0 or hop_p.max() > 1):
            raise ValueError("plan arrays out of range")
        return cls(successor, first_action, costs, hop_p)


class SSPPlanner:
    """Plans on a model with the paper's Dijkstra SSP.

    Between plans it keeps the eq. 1 graph, the paths and each state's eq. 3 hop (action and
    probability toward its successor), and recomputes them only where the model, a distance or
    the successor changed: a replan costs work proportional to what the last episode changed,
    and one Dijkstra where that is cheaper (``paths.incremental`` says which it was).
    """

    def __init__(self, n_states: int, n_actions: int, *, omega: float,
                 action_costs: npt.ArrayLike) -> None:
        self.graph = CostGraph(n_states, n_actions, omega=omega, action_costs=action_costs)
        self.paths = GoalPaths(n_states)
        self._hop_target = np.full(n_states, -1, dtype=np.int64)
        self._hop_action = np.full(n_states, -1, dtype=np.int64)
        self._hop_p = np.zeros(n_states)

    def plan(self, model: TransitionModel, goals: npt.ArrayLike) -> Plan:
        """Every state's stochastic shortest path to ``goals`` under ``model``."""
        goals = np.unique(np.asarray(goals, dtype=np.int64))
        if goals.size == 0:
            return Plan.empty(model.n_states)
        changed = self.graph.sync(model)
        self.paths.update(self.graph, model, goals, self.graph.last_changes)
        successor, costs = self.paths.successor.copy(), self.paths.distance.copy()
        self._update_hops(model, successor, changed)
        on_path = successor >= 0
        return Plan(successor, np.where(on_path, self._hop_action, -1), costs,
                    np.where(on_path, self._hop_p, 0.0))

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
