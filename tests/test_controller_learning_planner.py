"""The SSP planner: SPEC's worked example exactly, and properties on random small models."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.learning import CHAIN_COSTS, chain_model

from controller.learning import SSPPlanner, TransitionModel

# ----------------------------------------------------------------------------- worked example

@pytest.mark.parametrize(("omega", "path", "actions", "cost", "vssp"), [
    (0.0, [0, 2, 4], [2, 2], 3.0, 0.36),
    (1.0, [0, 1, 2, 3, 4], [0, 0, 0, 0], 3.0556, 0.6561),
    (0.4, [0, 2, 3, 4], [2, 0, 0], 3.5602, 0.486),
])
def test_worked_example(omega: float, path: list[int], actions: list[int], cost: float,
                        vssp: float) -> None:
    plan = SSPPlanner(5, 4, omega=omega, action_costs=CHAIN_COSTS).plan(chain_model(), [4])
    assert plan.path(0) == path
    assert plan.actions(0) == actions
    assert plan.cost(0) == pytest.approx(cost, abs=5e-5)
    assert plan.value(0, actions[0]) == pytest.approx(vssp, rel=1e-12)
    assert [plan.value(0, a) for a in range(4) if a != actions[0]] == [0.0, 0.0, 0.0]


def test_goal_and_unreachable_states() -> None:
    model = TransitionModel.from_counts(4, 2, [0, 1], [0, 0], [1, 2], [1, 1])  # 3 isolated
    plan = SSPPlanner(4, 2, omega=1.0, action_costs=[1.0, 1.0]).plan(model, [2])
    assert plan.path(2) == [2] and plan.cost(2) == 0.0 and plan.actions(2) == []
    assert plan.value(2, 0) == 0.0 and plan.value(2, 1) == 0.0
    assert plan.path(3) == [] and plan.cost(3) == np.inf and plan.value(3, 0) == 0.0
    assert plan.path(0) == [0, 1, 2] and plan.value(0, 0) == 1.0


def test_no_goals_gives_the_empty_plan() -> None:
    plan = SSPPlanner(5, 4, omega=1.0, action_costs=CHAIN_COSTS).plan(chain_model(), [])
    assert np.all(plan.values == 0.0) and np.all(plan.first_action == -1)


# ----------------------------------------------------------------------------- properties

@st.composite
def small_models(draw: st.DrawFn) -> tuple[int, int, np.ndarray, list[int], float, np.ndarray]:
    """A random count table N[s, a, s'] with goals, omega and action costs."""
    n_states = draw(st.integers(2, 7))
    n_actions = draw(st.integers(1, 4))
    counts = np.zeros((n_states, n_actions, n_states), dtype=np.int64)
    cells = st.tuples(st.integers(0, n_states - 1), st.integers(0, n_actions - 1),
                      st.integers(0, n_states - 1), st.integers(1, 5))
    for s, a, s2, n in draw(st.lists(cells, min_size=1, max_size=30)):
        counts[s, a, s2] += n
    goals = draw(st.lists(st.integers(0, n_states - 1), min_size=1, max_size=2, unique=True))
    omega = draw(st.sampled_from([0.0, 0.4, 1.0, 2.0]))
    costs = np.array(draw(st.lists(st.sampled_from([0.5, 1.0, 1.5]), min_size=n_actions,
                                   max_size=n_actions)))
    return n_states, n_actions, counts, goals, omega, costs


def model_of(counts: np.ndarray) -> TransitionModel:
    s, a, s2 = np.nonzero(counts)
    return TransitionModel.from_counts(counts.shape[0], counts.shape[1], s, a, s2,
                                       counts[s, a, s2])


def brute_force_costs(counts: np.ndarray, goals: list[int], omega: float,
                      action_costs: np.ndarray, mu: float = 1e-6) -> np.ndarray:
    """Eq. 1 edge costs written out with loops, then Floyd-Warshall to the goal set."""
    n_states, n_actions, _ = counts.shape
    visits = counts.sum(axis=2)
    distance = np.full((n_states, n_states), np.inf)
    np.fill_diagonal(distance, 0.0)
    for s, s2 in itertools.product(range(n_states), repeat=2):
        seen = [a for a in range(n_actions) if counts[s, a, s2] > 0]
        if s == s2 or not seen:
            continue
        total_p = sum(counts[s, a, s2] / visits[s, a] if visits[s, a] else mu
                      for a in range(n_actions))
        distance[s, s2] = min(action_costs[a] for a in seen) * total_p ** (-omega)
    for k, i, j in itertools.product(range(n_states), repeat=3):
        distance[i, j] = min(distance[i, j], distance[i, k] + distance[k, j])
    return distance[:, goals].min(axis=1)


@settings(max_examples=150, deadline=None)
@given(small_models())
def test_dijkstra_costs_equal_brute_force(case: tuple) -> None:
    n_states, n_actions, counts, goals, omega, costs = case
    plan = SSPPlanner(n_states, n_actions, omega=omega, action_costs=costs).plan(
        model_of(counts), goals)
    np.testing.assert_allclose(plan.costs, brute_force_costs(counts, goals, omega, costs),
                               rtol=1e-9)


@settings(max_examples=150, deadline=None)
@given(small_models())
def test_paths_and_vssp_follow_eq_3(case: tuple) -> None:
    n_states, n_actions, counts, goals, omega, costs = case
    plan = SSPPlanner(n_states, n_actions, omega=omega, action_costs=costs).plan(
        model_of(counts), goals)
    visits = np.maximum(counts.sum(axis=2), 1)
    assert np.all((plan.values >= 0.0) & (plan.values <= 1.0))
    for s in range(n_states):
        path = plan.path(s)
        if not path or s in goals:
            assert all(plan.value(s, a) == 0.0 for a in range(n_actions))
            continue
        assert path[-1] in goals and len(set(path)) == len(path)
        product = 1.0
        for state, nxt, action in zip(path, path[1:], plan.actions(s), strict=False):
            p = counts[state, :, nxt] / visits[state]
            assert action == int(np.argmax(p))  # largest P, lowest index on ties
            product *= p[action]
        assert plan.value(s, plan.actions(s)[0]) == pytest.approx(product, rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(small_models(), st.lists(st.tuples(st.integers(0, 6), st.integers(0, 3),
                                          st.integers(0, 6)), max_size=20))
def test_incremental_replan_equals_a_cold_plan(case: tuple, extra: list) -> None:
    n_states, n_actions, counts, goals, omega, costs = case
    model = model_of(counts)
    warm = SSPPlanner(n_states, n_actions, omega=omega, action_costs=costs)
    warm.plan(model, goals)
    for s, a, s2 in extra:
        model.observe(s % n_states, a % n_actions, s2 % n_states)
    replanned = warm.plan(model, goals)
    cold = SSPPlanner(n_states, n_actions, omega=omega, action_costs=costs).plan(model, goals)
    for name, array in replanned.to_arrays().items():
        np.testing.assert_array_equal(array, cold.to_arrays()[name], err_msg=name)
