"""SSPQL with an exact stochastic shortest path on the learned model (beyond the paper).

The paper's Dijkstra (eq. 1) approximates the expected cost to the goal. Here it is solved
exactly (Bertsekas' stochastic shortest path problem) on the learned model:

1. Proper part: the states from which some policy reaches a goal with probability 1 under the
   model, and the actions that keep it so (every seen outcome stays in the set, none is a
   termination outside the goals). Computed as the usual fixpoint: drop states that cannot
   reach a goal through allowed actions, re-derive the allowed actions, repeat.
2. Value iteration on expected cost ``J(s) = min_a c(a) + sum_s' P(s'|s,a) J(s')`` over that
   part (``J = 0`` at goals), from ``J = 0`` until the largest change is below ``TOLERANCE``.
3. Among the actions within ``TOLERANCE`` of the minimum, a second value iteration on expected
   steps picks the one reaching the goal in fewer expected steps (then the lowest index).

The bonus then follows eq. 4 as in SSPQL: ``Vssp(s, a*) = 1`` for the optimal action of a
proper state (its policy reaches the goal with probability 1, the exact counterpart of eq. 3's
path probability) and 0 elsewhere. States outside the proper part get no bonus: where every
route risks a dead end (FrozenLake's holes), this learner is Q-learning.

The plan's ``path(s)`` follows, from each state, the optimal action's outcome with the lowest
expected cost (then the most likely): ``J`` falls strictly along it, so it always ends at a goal.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from controller.learning.model import FloatArray, IntArray, TransitionModel, Transitions
from controller.learning.planner import Plan
from controller.learning.sspql import Planner, SSPAgent, SSPConfig

# scipy is imported where it is used (and when a planner is made, so that the first plan,
# maybe inside a control tick, does not wait for it): a process that only reads the
# configuration (a driver checking the learners' names and parameters) does not load it

TOLERANCE = 1e-10
"""Convergence threshold of both value iterations, relative to the largest value (>= 1)."""
TIE_TOLERANCE = 1e-7
"""Actions whose expected cost is within this (relative) of the best count as tied."""
MAX_SWEEPS = 100_000
"""Upper bound on value-iteration sweeps (one sweep per hop of the longest route, roughly)."""


class ExactSSPPlanner:
    """Plans by value iteration on the learned model's proper part (see the module doc)."""

    def __init__(self, n_states: int, n_actions: int, *, action_costs: npt.ArrayLike) -> None:
        import scipy.sparse.csgraph  # noqa: F401 - loaded with the planner, not at its first plan

        self.n_states = n_states
        self.n_actions = n_actions
        self.action_costs = np.asarray(action_costs, dtype=np.float64)

    def plan(self, model: TransitionModel, goals: npt.ArrayLike) -> Plan:
        """The exact SSP policy toward ``goals`` under ``model``, as a :class:`Plan`."""
        n, n_actions = self.n_states, self.n_actions
        goals = np.unique(np.asarray(goals, dtype=np.int64))
        if goals.size == 0:
            return Plan.empty(n)
        is_goal = np.zeros(n, dtype=bool)
        is_goal[goals] = True
        rows = model.rows()
        pair = rows.state * n_actions + rows.action
        allowed = _proper_actions(rows, pair, model.visits.ravel() > 0, is_goal)
        keep = allowed[pair]
        pair, target = pair[keep], rows.next_state[keep]
        p = rows.n[keep] / model.visits.ravel()[pair]
        candidates = np.flatnonzero(allowed)
        step_cost = np.tile(self.action_costs, n)

        cost_to_go, q_cost = _value_iteration(n, n_actions, candidates, pair, target, p,
                                              step_cost)
        slack = TIE_TOLERANCE * max(1.0, float(np.max(cost_to_go, initial=0.0,
                                                       where=np.isfinite(cost_to_go))))
        best = candidates[q_cost[candidates] <= cost_to_go[candidates // n_actions] + slack]
        on_best = np.isin(pair, best)
        _, q_steps = _value_iteration(n, n_actions, best, pair[on_best], target[on_best],
                                      p[on_best], np.ones(n * n_actions))
        first_action = _argmin_per_state(n, n_actions, best, q_steps[best])
        successor = _nearest_outcome(n, n_actions, first_action, pair, target, p, cost_to_go)
        proper = first_action >= 0
        cost_to_go[~proper & ~is_goal] = np.inf
        # Every hop of a proper policy keeps the goal certain: Vssp = 1 along the path.
        return Plan(successor, first_action, cost_to_go, np.where(proper, 1.0, 0.0))


def _proper_actions(rows: Transitions, pair: IntArray, tried: npt.NDArray[np.bool_],
                    is_goal: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Per flat pair ``s * A + a``: True if the pair keeps the goal reachable w.p. 1."""
    n = is_goal.size
    failure = (rows.terminal_count > 0) & ~is_goal[rows.next_state]
    not_goal = ~is_goal[rows.state]
    alive = np.ones(n, dtype=bool)
    while True:
        bad = np.zeros(tried.size, dtype=bool)
        bad[pair[failure | ~alive[rows.next_state]]] = True
        allowed = tried & ~bad
        allowed[np.repeat(is_goal, tried.size // n)] = False  # goals absorb: no actions
        edge = allowed[pair] & not_goal & (rows.state != rows.next_state)
        reach = _reaches(n, rows.next_state[edge], rows.state[edge], np.flatnonzero(is_goal))
        if np.array_equal(reach, alive):
            return allowed
        alive = reach


def _reaches(n: int, sources: IntArray, targets: IntArray, roots: IntArray) -> np.ndarray:
    """States reachable from ``roots`` over edges ``sources -> targets`` (one BFS)."""
    import scipy.sparse as sp  # where used (see the imports above)
    from scipy.sparse.csgraph import breadth_first_order

    virtual = n  # a virtual root joined to every root makes it one single-source BFS
    graph = sp.csr_array((np.ones(sources.size + roots.size),
                          (np.r_[sources, np.full(roots.size, virtual)], np.r_[targets, roots])),
                         shape=(n + 1, n + 1))
    order = breadth_first_order(graph, virtual, directed=True, return_predecessors=False)
    reach = np.zeros(n + 1, dtype=bool)
    reach[order] = True
    return reach[:n]


def _value_iteration(n: int, n_actions: int, pairs: IntArray, row_pair: IntArray,
                     row_target: IntArray, row_p: FloatArray,
                     step_cost: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Expected cost to the goals using only ``pairs``: (J per state, Q per flat pair).

    The rows given must be those of ``pairs``. A pair's self-loop is solved in closed form,
    ``Q = (c + sum_{s' != s} P J(s')) / (1 - P(s|s,a))`` (the cost of repeating the action
    until it leaves), so sticky actions do not slow the iteration down. States without pairs
    (goals) keep ``J = 0``; a pair that never leaves its state costs inf.
    """
    states = pairs // n_actions
    moves = row_target != row_pair // n_actions
    stay = np.bincount(row_pair[~moves], weights=row_p[~moves], minlength=n * n_actions)
    leave = np.clip(1.0 - stay[pairs], 0.0, 1.0)
    row_pair, row_target, row_p = row_pair[moves], row_target[moves], row_p[moves]
    cost_to_go = np.zeros(n)
    q = np.full(n * n_actions, np.inf)
    for _ in range(MAX_SWEEPS):
        expected = np.bincount(row_pair, weights=row_p * cost_to_go[row_target],
                               minlength=n * n_actions)[pairs] + step_cost[pairs]
        with np.errstate(divide="ignore"):
            q[pairs] = np.where(leave > 0.0, expected / leave, np.inf)
        updated = np.zeros(n)
        updated[states] = np.inf
        np.minimum.at(updated, states, q[pairs])
        change = float(np.abs(updated - cost_to_go).max(initial=0.0))
        cost_to_go = updated
        if change <= TOLERANCE * max(1.0, float(cost_to_go.max(initial=0.0))):
            break
    return cost_to_go, q


def _argmin_per_state(n: int, n_actions: int, pairs: IntArray, values: FloatArray) -> IntArray:
    """Per state, the action of ``pairs`` with the smallest value (lowest index on ties)."""
    first_action = np.full(n, -1, dtype=np.int64)
    order = np.lexsort((pairs % n_actions, values, pairs // n_actions))
    states = pairs[order] // n_actions
    first = np.r_[True, states[1:] != states[:-1]] if states.size else np.zeros(0, bool)
    first_action[states[first]] = pairs[order][first] % n_actions
    return first_action


def _nearest_outcome(n: int, n_actions: int, first_action: IntArray, pair: IntArray,
                     target: IntArray, p: FloatArray, cost_to_go: FloatArray) -> IntArray:
    """Per state, the outcome of its action with the lowest J (then highest P, lowest s')."""
    successor = np.full(n, -1, dtype=np.int64)
    state = pair // n_actions
    mine = (first_action[state] == pair % n_actions) & (target != state)
    state, target, p = state[mine], target[mine], p[mine]
    order = np.lexsort((target, -p, cost_to_go[target], state))
    state, target = state[order], target[order]
    first = np.r_[True, state[1:] != state[:-1]] if state.size else np.zeros(0, bool)
    successor[state[first]] = target[first]
    return successor


class ExactSSPQLConfig(SSPConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of sspql_exact: SSPQL's, without omega (there is no eq. 1 to weigh)."""


class ExactSSPQLAgent(SSPAgent):
    """SSPQL whose bonus comes from the exact SSP of the learned model (module doc)."""

    name = "sspql_exact"
    config: ExactSSPQLConfig
    config_type = ExactSSPQLConfig

    def _make_planner(self) -> Planner:
        return ExactSSPPlanner(self.n_states, self.n_actions, action_costs=self.action_costs)
