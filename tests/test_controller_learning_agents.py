"""Q-learning and SSPQL behind the one agent API: choices, goals, replanning, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.learning import LEARNERS, make_agent


def random_mdp(seed: int, n_states: int, n_actions: int) -> np.ndarray:
    """Transition probabilities P[s, a, s'] with two to three outcomes per pair."""
    rng = np.random.default_rng(seed)
    p = np.zeros((n_states, n_actions, n_states))
    for s in range(n_states):
        for a in range(n_actions):
            outcomes = rng.choice(n_states, size=rng.integers(2, 4), replace=False)
            p[s, a, outcomes] = rng.dirichlet(np.ones(outcomes.size))
    return p


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(3, 8), st.integers(2, 4),
       st.sampled_from(["episode", "step", 3]))
def test_sspql_with_w_ssp_zero_chooses_exactly_as_qlearning(
        seed: int, n_states: int, n_actions: int, replan: str | int) -> None:
    p = random_mdp(seed, n_states, n_actions)
    goal = n_states - 1
    q = make_agent("qlearning", n_states, n_actions, seed=seed)
    ssp = make_agent("sspql", n_states, n_actions, seed=seed, w_ssp=0.0, replan=replan)
    world = np.random.default_rng(seed + 1)
    s = 0
    for step in range(300):
        a = q.act(s)
        assert ssp.act(s) == a
        s_next = int(world.choice(n_states, p=p[s, a]))
        done = s_next == goal
        for agent in (q, ssp):
            agent.observe(s, a, 1.0 if done else 0.0, s_next, done)
        if done or step % 40 == 39:
            q.end_episode()
            ssp.end_episode()
            s = 0
        else:
            s = s_next
    np.testing.assert_array_equal(q.q, ssp.q)
    assert [q.greedy(s) for s in range(n_states)] == [ssp.greedy(s) for s in range(n_states)]


def test_the_bonus_steers_the_policy_along_the_plan() -> None:
    agent = make_agent("sspql", 5, 2, seed=0, goal_states=[4], epsilon=0.0)
    for s in range(4):  # action 1 moves right, action 0 stays
        agent.observe(s, 1, 0.0, s + 1, False)
        agent.observe(s, 0, 0.0, s, False)
    agent.end_episode()
    assert agent.plan.path(0) == [0, 1, 2, 3, 4]
    assert [agent.greedy(s) for s in range(4)] == [1, 1, 1, 1]
    values = agent.policy_values(0)
    assert values[1] == pytest.approx(1.5 * 1.0 ** -1.0 * 1.0) and values[0] == 0.0


@pytest.mark.parametrize("kappa", [0.0, 0.5, 1.0, 2.0])
def test_bonus_weight_is_eq_5(kappa: float) -> None:
    agent = make_agent("sspql", 2, 2, w_ssp=1.5, kappa=kappa)
    assert agent.bonus_weight(0, 0) == 1.5  # untried: max(1, 0) = 1
    for _ in range(4):
        agent.observe(0, 0, 0.0, 1, False)
    assert agent.bonus_weight(0, 0) == pytest.approx(1.5 * 4 ** -kappa)


def test_goals_are_learned_by_rule_or_given() -> None:
    positive = make_agent("sspql", 4, 2)
    terminal = make_agent("sspql", 4, 2, goal_rule="terminal")
    fixed = make_agent("sspql", 4, 2, goal_states=[1])
    for agent in (positive, terminal, fixed):
        agent.observe(0, 0, -1.0, 2, True)  # a failure
        agent.observe(0, 1, 1.0, 3, True)   # a success
        agent.observe(0, 1, 5.0, 1, False)  # positive but not terminal
    assert positive.goals.states.tolist() == [3]
    assert terminal.goals.states.tolist() == [2, 3]
    assert fixed.goals.states.tolist() == [1]


@pytest.mark.parametrize(("replan", "expected"), [
    ("episode", [False, False, False, True]),  # after each of 3 steps, then at the episode end
    ("step", [True, True, True, False]),
    (2, [False, True, False, False]),
])
def test_replan_option(replan: str | int, expected: list[bool]) -> None:
    agent = make_agent("sspql", 4, 1, goal_states=[3], replan=replan)
    replanned = []
    for s in range(3):
        before = agent.plan
        agent.observe(s, 0, 0.0, s + 1, s == 2)
        replanned.append(agent.plan is not before)
    before = agent.plan
    agent.end_episode()
    replanned.append(agent.plan is not before)
    assert replanned == expected
    # Every-2-steps last planned after step 2, before the step into the goal was seen.
    assert agent.plan.path(0) == ([] if replan == 2 else [0, 1, 2, 3])


def test_random_ties_are_seeded() -> None:
    a = [make_agent("qlearning", 3, 4, seed=7).greedy(0) for _ in range(3)]
    many = {make_agent("qlearning", 3, 4, seed=seed).greedy(0) for seed in range(40)}
    assert len(set(a)) == 1 and many == {0, 1, 2, 3}


def test_registry_names_every_learner() -> None:
    assert set(LEARNERS) == {"qlearning", "sspql", "sspql_exact", "dyna_q",
                             "prioritized_sweeping"}


@pytest.mark.parametrize(("call", "error", "match"), [
    (lambda: make_agent("sarsa", 3, 2), ValueError, "unknown learner 'sarsa'"),
    (lambda: make_agent("qlearning", 3, 2, w_ssp=1.0), ValueError, "unknown parameter 'w_ssp'"),
    (lambda: make_agent("sspql", 3, 2, gama=0.9), ValueError, "unknown parameter 'gama'"),
    (lambda: make_agent("sspql", 3, 2, gamma=1.5), ValueError, "gamma must be in"),
    (lambda: make_agent("sspql", 3, 2, gamma="high"), ValueError, r"\$.gamma"),
    (lambda: make_agent("sspql", 3, 2, alpha=0.0), ValueError, "alpha"),
    (lambda: make_agent("sspql", 3, 2, omega=-1.0), ValueError, "omega"),
    (lambda: make_agent("sspql", 3, 2, kappa=math.nan), ValueError, "kappa"),
    (lambda: make_agent("sspql", 3, 2, action_costs=[1.0]), ValueError, "action_costs has 1"),
    (lambda: make_agent("sspql", 3, 2, action_costs=0.0), ValueError, "action_costs"),
    (lambda: make_agent("sspql", 3, 2, replan="sometimes"), ValueError, "replan"),
    (lambda: make_agent("sspql", 3, 2, replan=0), ValueError, "replan"),
    (lambda: make_agent("sspql", 3, 2, goal_rule="any"), ValueError, "goal_rule"),
    (lambda: make_agent("sspql", 3, 2, goal_states=[3]), ValueError, "goal state"),
    (lambda: make_agent("sspql", 3, 2, goal_states=[]), ValueError, "goal_states is empty"),
    (lambda: make_agent("sspql", 0, 2), ValueError, "n_states"),
    (lambda: make_agent("qlearning", 3, 2.5), ValueError, "n_actions"),  # type: ignore[call-overload]
    (lambda: make_agent("qlearning", 3, 2, seed=-1), ValueError, "seed"),
])
def test_bad_construction_is_refused_by_name(call, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        call()


@pytest.mark.parametrize("name", ["qlearning", "sspql"])
@pytest.mark.parametrize(("call", "error", "match"), [
    (lambda g: g.act(3), ValueError, "state must be in"),
    (lambda g: g.greedy(-1), ValueError, "state must be in"),
    (lambda g: g.act(1.0), TypeError, "state must be an integer"),
    (lambda g: g.act(True), TypeError, "state must be an integer"),
    (lambda g: g.observe(0, 2, 0.0, 1, False), ValueError, "action must be in"),
    (lambda g: g.observe(0, 1, 0.0, 5, False), ValueError, "next state must be in"),
    (lambda g: g.observe(0, 1, math.nan, 1, False), ValueError, "reward must be a finite"),
    (lambda g: g.observe(0, 1, math.inf, 1, False), ValueError, "reward must be a finite"),
    (lambda g: g.observe(0, 1, "1", 1, False), ValueError, "reward"),
    (lambda g: g.observe(0, 1, 0.0, 1, "yes"), TypeError, "terminated must be a bool"),
])
def test_bad_calls_are_refused_and_change_nothing(name: str, call, error: type,
                                                  match: str) -> None:
    agent = make_agent(name, 3, 2)
    with pytest.raises(error, match=match):
        call(agent)
    assert agent.steps == 0 and not agent.q.any()


def test_numpy_scalars_are_accepted() -> None:
    agent = make_agent("sspql", 3, 2, gamma=np.float64(0.9), replan=np.int64(2))
    agent.observe(np.int64(0), np.int32(1), np.float32(1.0), np.int64(2), np.True_)
    assert agent.act(np.int64(1)) in (0, 1) and agent.config.gamma == 0.9
