"""Ground truth for tabular Gymnasium environments: exact dynamic programming on ``env.P``.

Gymnasium's toy-text envs (FrozenLake, Taxi, CliffWalking) publish their dynamics as
``env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]``. From it this module
builds a :class:`TabularMDP` and computes, exactly (no sampling):

- the optimal score: the largest expected undiscounted return within the episode's horizon
  (its time limit, or the cap the benchmark imposes), by backward induction over the horizon,
  and likewise the worst, so the range of every policy's score is known;
- the score of any stationary policy (a distribution over actions per state) over the same
  horizon, from the env's initial-state distribution.

Measured here: FrozenLake-v1 (4x4, slippery, 100 steps) 0.7442, FrozenLake8x8-v1 (200 steps)
0.9132, Taxi-v4 (200 steps) 7.93, CliffWalking-v1 -13 (see /work/shared/DEPENDENCIES.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

FloatArray = npt.NDArray[np.float64]

START_STATES = {"CliffWalking": 36}
"""Initial states of envs whose ``unwrapped`` keeps no initial distribution (by class name)."""


@dataclass(frozen=True)
class TabularMDP:
    """A finite MDP with a horizon: everything needed to score policies exactly."""

    n_states: int
    n_actions: int
    reward: FloatArray
    """Expected reward of each flat pair ``s * A + a`` (length ``S * A``)."""
    continuation: sp.csr_array
    """``[s * A + a, s']``: probability of moving to ``s'`` without terminating."""
    initial: FloatArray
    """Distribution of the first state."""
    horizon: int
    """Steps per episode (the env's time limit or the benchmark's cap)."""


def tabular_mdp(env: gym.Env[Any, Any], horizon: int | None = None) -> TabularMDP | None:
    """The MDP of ``env`` if it publishes ``P`` (toy-text), else None.

    ``horizon`` defaults to the env's time limit; an env without one needs it given.
    """
    inner = env.unwrapped
    table = getattr(inner, "P", None)
    if table is None:
        return None
    if horizon is None:
        horizon = env.spec.max_episode_steps if env.spec is not None else None
        if horizon is None:
            raise ValueError(f"{env.spec.id if env.spec else env} has no time limit: "
                             "give the horizon (the benchmark's step cap)")
    n_states = int(env.observation_space.n)  # type: ignore[attr-defined]
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    reward = np.zeros(n_states * n_actions)
    rows, columns, values = [], [], []
    for s in range(n_states):
        for a in range(n_actions):
            for p, s_next, r, terminated in table[s][a]:
                reward[s * n_actions + a] += p * r
                if not terminated:
                    rows.append(s * n_actions + a)
                    columns.append(s_next)
                    values.append(p)
    continuation = sp.csr_array((values, (rows, columns)),
                                shape=(n_states * n_actions, n_states))
    return TabularMDP(n_states, n_actions, reward, continuation,
                      _initial_distribution(inner, n_states), int(horizon))


def _initial_distribution(inner: Any, n_states: int) -> FloatArray:
    initial = getattr(inner, "initial_state_distrib", None)
    if initial is not None:
        return np.asarray(initial, dtype=np.float64)
    start = START_STATES.get(type(inner).__name__.removesuffix("Env"))
    if start is None:
        raise ValueError(f"unknown initial state of {type(inner).__name__}")
    distribution = np.zeros(n_states)
    distribution[start] = 1.0
    return distribution


def optimal_score(mdp: TabularMDP) -> float:
    """The best expected return within the horizon (backward induction, non-stationary)."""
    return _extreme_score(mdp, best=True)


def score_range(mdp: TabularMDP) -> tuple[float, float]:
    """The worst and the best expected return any policy can have within the horizon.

    Every policy's score lies in this range, so an interval over seeds can be clipped to it.
    """
    return _extreme_score(mdp, best=False), _extreme_score(mdp, best=True)


def _extreme_score(mdp: TabularMDP, *, best: bool) -> float:
    value = np.zeros(mdp.n_states)
    for _ in range(mdp.horizon):
        q = (mdp.reward + mdp.continuation @ value).reshape(mdp.n_states, mdp.n_actions)
        value = q.max(axis=1) if best else q.min(axis=1)
    return float(mdp.initial @ value)


def policy_score(mdp: TabularMDP, policy: FloatArray) -> float:
    """Expected return within the horizon of the stationary ``policy[s, a]`` (rows sum to 1)."""
    if policy.shape != (mdp.n_states, mdp.n_actions):
        raise ValueError(f"policy must be ({mdp.n_states}, {mdp.n_actions}), got {policy.shape}")
    chooser = sp.csr_array(
        (policy.ravel(), (np.repeat(np.arange(mdp.n_states), mdp.n_actions),
                          np.arange(mdp.n_states * mdp.n_actions))),
        shape=(mdp.n_states, mdp.n_states * mdp.n_actions))
    step = chooser @ mdp.continuation
    reward = chooser @ mdp.reward
    value = np.zeros(mdp.n_states)
    for _ in range(mdp.horizon):
        value = reward + step @ value
    return float(mdp.initial @ value)


def target_score(optimum: float, fraction: float = 0.95) -> float:
    """The score counted as ``fraction`` of optimal: within ``1 - fraction`` of ``|optimum|``.

    For a positive optimum this is ``fraction * optimum``; for a negative one (costs, e.g.
    CliffWalking's -13) it allows 5% more cost, ``optimum - 0.05 * |optimum|``.
    """
    return optimum - (1.0 - fraction) * abs(optimum)


def discounted_optimal_policy(mdp: TabularMDP, gamma: float) -> FloatArray:
    """The greedy policy of the optimal discounted Q (value iteration to a change of at most
    1e-12, no horizon), as ``policy[s, a]`` with tied best actions (within 1e-9) as a
    uniform mixture.

    A learner with discount ``gamma`` converges at best to this policy, so its
    :func:`policy_score` is the score the learner can hold: on FrozenLake8x8-v1 gamma 0.99's
    scores below 95% of the (undiscounted) optimum, gamma 0.995's above. ``gamma`` in [0, 1).
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    value = np.zeros(mdp.n_states)
    while True:
        q = (mdp.reward + gamma * (mdp.continuation @ value)).reshape(mdp.n_states, mdp.n_actions)
        new = q.max(axis=1)
        if np.max(np.abs(new - value)) <= 1e-12:
            break
        value = new
    best = q >= q.max(axis=1, keepdims=True) - 1e-9
    return best / best.sum(axis=1, keepdims=True)
