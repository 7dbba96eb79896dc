"""train() on Gymnasium's toy-text environments (bounded in time)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from controller.learning import SSPQLAgent, make_agent, train


@pytest.mark.parametrize("name", ["qlearning", "sspql"])
def test_frozen_lake(name: str) -> None:
    env = gym.make("FrozenLake-v1")
    agent = make_agent(name, 16, 4, seed=0)
    steps = train(agent, env, 300)
    assert len(steps) == 300 and all(1 <= n <= 100 for n in steps)
    assert agent.episodes == 300 and agent.steps == sum(steps)
    if isinstance(agent, SSPQLAgent):
        assert agent.goals.states.tolist() == [15]
        assert np.isfinite(agent.plan.cost(0)) and agent.plan.path(0)[-1] == 15


def test_cliff_walking_without_a_positive_goal_is_q_learning() -> None:
    """CliffWalking's goal step pays -1: the default goal rule finds no goal (SPEC Goals)."""
    runs = []
    for name in ("qlearning", "sspql"):
        env = gym.make("CliffWalking-v1")
        agent = make_agent(name, 48, 4, seed=2)
        runs.append((train(agent, env, 30, max_steps=200), agent.q.copy()))
    assert runs[0][0] == runs[1][0] and all(n <= 200 for n in runs[0][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_cliff_walking_with_terminal_goals_plans() -> None:
    env = gym.make("CliffWalking-v1")
    agent = make_agent("sspql", 48, 4, seed=2, goal_rule="terminal")
    train(agent, env, 30, max_steps=300)
    assert agent.goals.states.tolist() == [47]


def test_training_in_chunks_equals_one_call_and_reports_episodes() -> None:
    whole = make_agent("sspql", 500, 6, seed=4)
    chunks = make_agent("sspql", 500, 6, seed=4)
    reports: list[tuple[int, int, float]] = []
    one = train(whole, gym.make("Taxi-v4"), 20)
    env = gym.make("Taxi-v4")
    split = train(chunks, env, 8) + train(chunks, env, 12,
                                          on_episode=lambda *r: reports.append(r))
    assert one == split
    np.testing.assert_array_equal(whole.q, chunks.q)
    assert [r[0] for r in reports] == list(range(12)) and [r[1] for r in reports] == one[8:]


def test_training_seed_argument_changes_the_run() -> None:
    runs = [train(make_agent("qlearning", 16, 4, seed=0), gym.make("FrozenLake-v1"), 20,
                  seed=seed) for seed in (0, 0, 1)]
    assert runs[0] == runs[1] != runs[2]


def test_spaces_must_match() -> None:
    with pytest.raises(TypeError, match="observation space must be Discrete"):
        train(make_agent("qlearning", 4, 2), gym.make("CartPole-v1"), 1)
    with pytest.raises(ValueError, match="the env has 16 observations, the agent 15"):
        train(make_agent("qlearning", 15, 4), gym.make("FrozenLake-v1"), 1)
    with pytest.raises(ValueError, match="max_steps"):
        train(make_agent("qlearning", 16, 4), gym.make("FrozenLake-v1"), 1, max_steps=0)
