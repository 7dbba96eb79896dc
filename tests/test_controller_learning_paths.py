"""Repaired shortest paths (controller.learning.paths) against cold scipy Dijkstra plans."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra

from controller.learning import SSPPlanner, TransitionModel
from controller.learning import paths as paths_module
from controller.learning.graph import EdgeChanges
from controller.learning.paths import GoalPaths

COSTS = (0.5, 1.0, 1.5, 2.0)  # few distinct costs: many ties for the successor rule


@contextmanager
def repair_always() -> Iterator[None]:
    """Let the repair scan the whole graph (small graphs would otherwise always plan cold)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(paths_module, "REPAIR_BUDGET", 10.0)
        yield


class DenseGraph:
    """A graph given as a dense forward cost matrix (inf: no edge), for any change at all."""

    def __init__(self, costs: np.ndarray) -> None:
        self.costs = costs.copy()

    def change(self, costs: np.ndarray) -> EdgeChanges:
        """Take the new costs; the edges that changed."""
        s, t = np.nonzero(costs != self.costs)
        change = EdgeChanges(s.astype(np.int64), t.astype(np.int64), self.costs[s, t],
                             costs[s, t])
        self.costs = costs.copy()
        return change

    def reversed_matrix(self) -> sp.csr_array:
        t, s = np.nonzero(np.isfinite(self.costs.T))
        return sp.csr_array((self.costs[s, t], (t, s)), shape=self.costs.shape)

    def out_edges(self, model: object, states: np.ndarray) -> tuple[np.ndarray, ...]:
        s, t = np.nonzero(np.isfinite(self.costs[states]))
        return states[s].astype(np.int64), t.astype(np.int64), self.costs[states[s], t]


def cold_answer(costs: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances and successors of one cold ``scipy`` Dijkstra, nothing else."""
    reversed_graph = DenseGraph(costs).reversed_matrix()
    d, predecessor, _ = dijkstra(reversed_graph, directed=True, indices=goals, min_only=True,
                                 return_predecessors=True)
    return d, np.where(predecessor >= 0, predecessor, -1)


def rule_successors(costs: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The successor rule written out: tight edges, least distance, then highest index."""
    successor = np.full(d.size, -1)
    for s in range(d.size):
        tight = [t for t in range(d.size)
                 if np.isfinite(costs[s, t]) and np.isfinite(d[s]) and d[t] + costs[s, t] == d[s]]
        if tight:
            successor[s] = min(tight, key=lambda t: (d[t], -t))
    return successor


@st.composite
def graphs_and_changes(draw: st.DrawFn) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """A random cost matrix with goals, then batches of changes (costs up, down, edges added
    and removed, goals added and dropped), each with its goal set."""
    n = draw(st.integers(2, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    density = draw(st.sampled_from([0.15, 0.3, 0.6]))

    def random_costs() -> np.ndarray:
        costs = np.where(rng.random((n, n)) < density, rng.choice(COSTS, (n, n)), np.inf)
        np.fill_diagonal(costs, np.inf)
        return costs

    costs = random_costs()
    goals = np.sort(rng.choice(n, int(rng.integers(1, 3)), replace=False))
    batches = []
    for _ in range(draw(st.integers(1, 5))):
        costs = costs.copy()
        k = draw(st.integers(1, 2 * n))
        s, t = rng.integers(0, n, k), rng.integers(0, n, k)
        costs[s, t] = random_costs()[s, t]  # a new cost, a new edge or a removed one
        np.fill_diagonal(costs, np.inf)
        if draw(st.booleans()):
            goals = np.union1d(goals, rng.choice(n, 1))
        elif goals.size > 1 and draw(st.booleans()):
            goals = np.delete(goals, int(rng.integers(goals.size)))
        batches.append((costs, goals))
    return random_costs() if draw(st.booleans()) else batches[0][0], batches


@settings(max_examples=300, deadline=None)
@given(graphs_and_changes())
def test_repairs_equal_cold_dijkstra_under_any_change(case: tuple) -> None:
    first, batches = case
    graph, paths = DenseGraph(first), GoalPaths(first.shape[0])
    with repair_always():
        paths.update(graph, None, batches[0][1], EdgeChanges.none())
        for costs, goals in batches:
            paths.update(graph, None, goals, graph.change(costs))
            assert paths.incremental
            d, successor = cold_answer(costs, goals)
            np.testing.assert_array_equal(paths.distance, d)  # bit for bit
            np.testing.assert_array_equal(paths.successor, rule_successors(costs, d))
            np.testing.assert_array_equal(paths.successor, successor)  # scipy's own choice


@settings(max_examples=150, deadline=None)
@given(graphs_and_changes())
def test_a_cold_plan_follows_the_successor_rule(case: tuple) -> None:
    _, batches = case
    for costs, goals in batches:
        paths = GoalPaths(costs.shape[0])
        paths.update(DenseGraph(costs), None, goals, EdgeChanges.none())
        assert not paths.incremental
        d, _ = cold_answer(costs, goals)
        np.testing.assert_array_equal(paths.distance, d)
        np.testing.assert_array_equal(paths.successor, rule_successors(costs, d))


def test_unreachable_goal_then_a_path_then_cut_again() -> None:
    inf = np.inf
    costs = np.array([[inf, 1.0, inf, inf],
                      [inf, inf, inf, inf],   # 1 leads nowhere yet
                      [inf, inf, inf, inf],
                      [inf, inf, inf, inf]])
    graph, paths = DenseGraph(costs), GoalPaths(4)
    with repair_always():
        paths.update(graph, None, np.array([2]), EdgeChanges.none())
        assert paths.distance.tolist() == [inf, inf, 0.0, inf]
        assert paths.successor.tolist() == [-1, -1, -1, -1]
        joined = costs.copy()
        joined[1, 2] = 2.0
        paths.update(graph, None, np.array([2]), graph.change(joined))
        assert paths.incremental
        assert paths.distance.tolist() == [3.0, 2.0, 0.0, inf]
        assert paths.successor.tolist() == [1, 2, -1, -1]
        paths.update(graph, None, np.array([2]), graph.change(costs))  # the edge removed
        assert paths.distance.tolist() == [inf, inf, 0.0, inf]
        assert paths.successor.tolist() == [-1, -1, -1, -1]
        paths.update(graph, None, np.array([1, 2]), EdgeChanges.none())  # a goal added
        assert paths.distance.tolist() == [1.0, 0.0, 0.0, inf]
        assert paths.successor.tolist() == [1, -1, -1, -1]


def test_ties_go_to_the_nearest_then_highest_successor() -> None:
    inf = np.inf
    costs = np.full((5, 5), inf)
    costs[0, [1, 2, 3]] = [2.0, 2.0, 1.0]  # 0 -> 1, 2 at distance 1 and 3 at 2: all cost 3
    costs[[1, 2], 4] = 1.0
    costs[3, 1] = 1.0
    paths = GoalPaths(5)
    paths.update(DenseGraph(costs), None, np.array([4]), EdgeChanges.none())
    assert paths.distance.tolist() == [3.0, 1.0, 1.0, 2.0, 0.0]
    assert paths.successor.tolist() == [2, 4, 4, 1, -1]
    # A cold plan checks scipy's choice against the rule (in blocks of rows) and fixes it.
    matrix = DenseGraph(costs).reversed_matrix()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(paths_module, "CHUNK", 2)
        for wrong in (1, 3):
            paths.successor[0] = wrong
            assert paths._off_rule(matrix.indptr, matrix.indices, matrix.data).tolist() == [0]
        paths.successor[0] = 2
        assert paths._off_rule(matrix.indptr, matrix.indices, matrix.data).tolist() == []


# ----------------------------------------------------------------------------- in the planner

def grid_model(side: int, rng: np.random.Generator) -> TransitionModel:
    """A torus where 4 actions mostly reach their neighbour (counts 1..9)."""
    n = side * side
    state = np.repeat(np.arange(n), 8)
    action = np.tile(np.repeat(np.arange(4), 2), n)
    moves = np.array([1, -1, side, -side])
    slip = np.tile([0, 1], 4 * n).astype(bool)
    target = (state + np.where(slip, moves[rng.integers(0, 4, state.size)], moves[action])) % n
    return TransitionModel.from_counts(n, 4, state, action, target,
                                       rng.integers(1, 10, state.size))


def test_the_planner_repairs_small_changes_and_plans_cold_for_large_ones() -> None:
    rng = np.random.default_rng(3)
    model = grid_model(40, rng)
    goals = np.array([0, 555])
    planner = SSPPlanner(1600, 4, omega=1.0, action_costs=np.ones(4))
    planner.plan(model, goals)
    assert not planner.paths.incremental  # nothing to repair yet
    repairs = []
    for observations in (1, 1, 3, 2000):
        for _ in range(observations):
            s, a = int(rng.integers(1600)), int(rng.integers(4))
            model.observe(s, a, int(model.successors(s, a)[0][0]))
        plan = planner.plan(model, goals)
        repairs.append(planner.paths.incremental)
        cold = SSPPlanner(1600, 4, omega=1.0, action_costs=np.ones(4)).plan(model, goals)
        for name, array in plan.to_arrays().items():
            np.testing.assert_array_equal(array, cold.to_arrays()[name], err_msg=name)
    assert repairs[:3] == [True, True, True] and repairs[3] is False
