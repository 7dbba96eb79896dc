"""Stage-2 learners: Dyna-Q, prioritized sweeping and SSPQL with an exact SSP planner."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.learning import CHAIN_COSTS, chain_model

from bench.compare import greedy_distribution
from bench.ground_truth import optimal_score, policy_score, tabular_mdp
from controller.learning import (
    Agent,
    ExactSSPPlanner,
    TransitionModel,
    make_agent,
    train,
)

MODEL_BASED = ["dyna_q", "prioritized_sweeping", "sspql", "sspql_exact"]


def run_chain(agent: Agent, episodes: int, length: int = 8) -> None:
    """A corridor: action 1 moves right, 0 left; reward 1 and the end on reaching the end."""
    for _ in range(episodes):
        s = 0
        for _ in range(200):
            a = agent.act(s)
            s_next = min(s + 1, length - 1) if a == 1 else max(s - 1, 0)
            done = s_next == length - 1
            agent.observe(s, a, float(done), s_next, done)
            if done:
                break
            s = s_next
        agent.end_episode()


@pytest.mark.parametrize("name", MODEL_BASED)
def test_model_based_learners_learn_the_corridor_in_a_few_episodes(name: str) -> None:
    agent = make_agent(name, 8, 2, seed=0)
    run_chain(agent, 3)
    assert [agent.greedy(s) for s in range(7)] == [1] * 7



@pytest.mark.parametrize(("name", "episodes", "at_least"), [
    ("dyna_q", 200, 0.9), ("prioritized_sweeping", 150, 0.9)])
def test_frozen_lake_against_its_exact_optimum(name: str, episodes: int,
                                               at_least: float) -> None:
    env = gym.make("FrozenLake-v1")
    mdp = tabular_mdp(env)
    assert mdp is not None and optimal_score(mdp) == pytest.approx(0.7442, abs=1e-4)
    agent = make_agent(name, 16, 4, seed=0, gamma=0.99)
    train(agent, env, episodes)
    assert policy_score(mdp, greedy_distribution(agent)) >= at_least * optimal_score(mdp)


def test_no_frozen_lake_route_is_safe() -> None:
    """With the true FrozenLake model no state reaches the goal with probability 1: the exact
    planner gives no bonus (where the learned model has seen every slip, sspql_exact is
    Q-learning)."""
    mdp = tabular_mdp(gym.make("FrozenLake-v1"))
    assert mdp is not None
    model = TransitionModel(16, 4)
    for pair, s_next in zip(*mdp.continuation.nonzero(), strict=True):
        s, a = divmod(int(pair), 4)
        model.observe(s, a, int(s_next))
    env = gym.make("FrozenLake-v1").unwrapped
    for s in range(16):
        for a in range(4):
            for _, s_next, reward, done in env.P[s][a]:  # type: ignore[attr-defined]
                if done and model.visits[s, a]:
                    model.observe(s, a, s_next, reward, done)
    plan = ExactSSPPlanner(16, 4, action_costs=np.ones(4)).plan(model, [15])
    assert not plan.values.any() and plan.path(14) == [] and plan.cost(0) == np.inf


def expected_costs(p: np.ndarray, costs: np.ndarray, goals: list[int],
                   policy: tuple[int, ...]) -> np.ndarray:
    """Expected cost to the goals of a deterministic policy (inf where it is improper).

    A state is proper when every state it can reach can still reach a goal (absorbing Markov
    chain); the costs of proper states solve a non-singular linear system.
    """
    n = p.shape[0]
    is_goal = np.isin(np.arange(n), goals)
    step = p[np.arange(n), list(policy)]
    step[is_goal] = 0.0  # goals absorb
    closure = (step > 0) | np.eye(n, dtype=bool)
    for _ in range(n):
        closure = closure | (closure.astype(int) @ closure.astype(int) > 0)
    can_finish = closure[:, is_goal].any(axis=1)
    proper = np.array([closure[s][~can_finish].sum() == 0 for s in range(n)])
    solve = proper & ~is_goal
    result = np.full(n, np.inf)
    result[is_goal] = 0.0
    if solve.any():
        system = np.eye(int(solve.sum())) - step[np.ix_(solve, solve)]
        result[solve] = np.linalg.solve(system, costs[np.array(policy)[solve]])
    return result


def brute_force(p: np.ndarray, costs: np.ndarray, goals: list[int]) -> np.ndarray:
    """The best expected cost of every state over all deterministic policies."""
    n, n_actions, _ = p.shape
    best = np.full(n, np.inf)
    for policy in itertools.product(range(n_actions), repeat=n):
        best = np.minimum(best, expected_costs(p, costs, goals, policy))
    return best


def test_exact_planner_on_the_worked_example() -> None:
    model = chain_model()
    p = np.zeros((5, 4, 5))
    rows = model.rows()
    p[rows.state, rows.action, rows.next_state] = rows.n / 10.0
    costs = np.array(CHAIN_COSTS)
    plan = ExactSSPPlanner(5, 4, action_costs=costs).plan(model, [4])
    np.testing.assert_allclose(plan.costs, brute_force(p, costs, [4]), rtol=1e-8)
    assert plan.path(0)[-1] == 4 and plan.value(0, plan.actions(0)[0]) == 1.0
    policy = tuple(int(a) if a >= 0 else 0 for a in plan.first_action)
    np.testing.assert_allclose(expected_costs(p, costs, [4], policy), plan.costs, rtol=1e-8)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 4), st.integers(1, 3))
def test_exact_planner_equals_brute_force_on_random_models(seed: int, n_states: int,
                                                           n_actions: int) -> None:
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 3, size=(n_states, n_actions, n_states)) * (
        rng.random((n_states, n_actions, n_states)) < 0.5)
    counts[:, :, :][counts.sum(axis=2) == 0, 0] = 1  # every pair tried at least once
    s, a, s2 = np.nonzero(counts)
    model = TransitionModel.from_counts(n_states, n_actions, s, a, s2, counts[s, a, s2])
    costs = rng.choice([0.5, 1.0, 2.0], size=n_actions)
    goals = [n_states - 1]
    plan = ExactSSPPlanner(n_states, n_actions, action_costs=costs).plan(model, goals)
    p = counts / counts.sum(axis=2, keepdims=True)
    expected = brute_force(p, costs, goals)
    np.testing.assert_allclose(plan.costs, expected, rtol=1e-7)
    proper = np.isfinite(expected) & (np.arange(n_states) != goals[0])
    assert np.array_equal(plan.values > 0, proper)
    for state in np.flatnonzero(proper):
        assert plan.path(int(state))[-1] == goals[0]


def test_exact_planner_avoids_dead_ends_and_terminal_failures() -> None:
    model = TransitionModel(4, 2)
    model.observe(0, 0, 3)          # action 0: straight to the goal...
    model.observe(0, 0, 2, 0.0, True)  # ...or a failure that ends the episode
    model.observe(0, 1, 1)          # action 1: a detour that always arrives
    model.observe(1, 0, 3)
    plan = ExactSSPPlanner(4, 2, action_costs=[1.0, 1.0]).plan(model, [3])
    assert plan.actions(0) == [1, 0] and plan.cost(0) == pytest.approx(2.0)
    assert plan.cost(2) == np.inf and plan.value(2, 0) == 0.0


def test_ties_go_to_fewer_expected_steps() -> None:
    model = TransitionModel(4, 2)
    model.observe(0, 0, 3)  # one step of cost 2
    model.observe(0, 1, 1)  # two steps of cost 1
    model.observe(1, 1, 3)
    plan = ExactSSPPlanner(4, 2, action_costs=[2.0, 1.0]).plan(model, [3])
    assert plan.cost(0) == pytest.approx(2.0) and plan.actions(0) == [0]


@pytest.mark.parametrize(("name", "params", "match"), [
    ("dyna_q", {"n_planning": -1}, "n_planning"),
    ("prioritized_sweeping", {"theta": -1.0}, "theta"),
    ("prioritized_sweeping", {"n_backups": -2}, "n_backups"),
    ("sspql_exact", {"omega": 1.0}, "unknown parameter 'omega'"),
    ("dyna_q", {"w_ssp": 1.0}, "unknown parameter 'w_ssp'"),
])
def test_bad_parameters(name: str, params: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_agent(name, 4, 2, **params)
