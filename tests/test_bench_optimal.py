"""The optimal-policy baseline of the paper bench: sampled model, value iteration."""

from __future__ import annotations

import numpy as np
import pytest

from bench.optimal import (
    landing_outcomes,
    sample_counts,
    transition_probabilities,
    value_iteration,
)
from controller.task import Discretiser


def test_value_iteration_takes_the_sure_way_to_the_goal() -> None:
    # states 0, 1, 2 (goal) and a failure column 3; action 0 moves right, action 1 gambles
    p = np.zeros((3, 2, 4))
    p[0, 0, 1] = 1.0
    p[1, 0, 2] = 1.0
    p[0, 1, 2], p[0, 1, 3] = 0.5, 0.5  # a shortcut that fails half the time
    p[1, 1, 1] = 1.0
    p[2, :, 2] = 1.0
    reward = np.array([0.0, 0.0, 1.0, 0.0])
    terminal = np.array([0.0, 0.0, 1.0, 1.0])
    policy, values = value_iteration(p, reward, terminal, gamma=0.9)
    assert list(policy[:2]) == [0, 0]
    assert values[0] == pytest.approx(0.9)
    assert values[1] == pytest.approx(1.0)


def test_unsampled_pairs_stay_put() -> None:
    counts = np.zeros((2, 2, 3))
    counts[0, 0, 1] = 3.0
    counts[0, 0, 0] = 1.0
    p = transition_probabilities(counts)
    assert p[0, 0].tolist() == [0.25, 0.75, 0.0]
    assert p[1, 1].tolist() == [0.0, 1.0, 0.0]
    assert np.allclose(p.sum(axis=2), 1.0)


def test_turn_model_sampling() -> None:
    disc = Discretiser()
    counts = sample_counts("turn", samples=2, seed=0)
    assert counts.shape == (24, 4, 25)
    assert counts.sum() > 0.7 * 24 * 4 * 2  # most samples start inside "A" as perceived
    reward, terminal = landing_outcomes("turn", disc)
    assert reward[disc.turn_goal_states()].tolist() == [1.0, 1.0]
    assert terminal[24] == 1.0 and reward[24] == 0.0  # leaving "A": the end, no reward
    # turning in place mostly stays in "A"; driving leaves it more often
    turning = counts[:, 2:, 24].sum() / counts[:, 2:, :].sum()
    driving = counts[:, :2, 24].sum() / counts[:, :2, :].sum()
    assert turning < driving


def test_policy_runs_count_the_transitions_they_see() -> None:
    from bench.optimal import make_env, run_policy

    env = make_env("turn")
    counts = np.zeros((24, 4, 25))
    try:
        policy = np.full(24, 2, dtype=np.int64)  # always turn left
        steps = run_policy(env, policy, 3, seed=0, epsilon=0.5, counts=counts)
    finally:
        env.close()
    assert counts.sum() == sum(steps)
    assert counts[:, 2].sum() > 0 and counts[:, [0, 1, 3]].sum() > 0  # epsilon explores
