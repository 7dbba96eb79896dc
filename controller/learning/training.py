"""Train any agent on any Gymnasium environment with Discrete observation and action spaces."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from controller.learning.base import Agent
from controller.learning.checks import check_count, check_index
from runtime.seeding import episode_seed

# gymnasium is imported where it is used: the learners themselves do not need it, and a
# process that only reads the configuration (a driver) does not load it
if TYPE_CHECKING:
    import gymnasium as gym

EpisodeCallback = Callable[[int, int, float], None]
"""Called after each episode with (episode index in this call, steps, total reward)."""


def train(
    agent: Agent,
    env: gym.Env[Any, Any],
    episodes: int,
    *,
    max_steps: int | None = None,
    seed: int | None = None,
    on_episode: EpisodeCallback | None = None,
) -> list[int]:
    """Run ``episodes`` learning episodes of ``agent`` in ``env``; steps of each episode.

    An episode ends when the env terminates or truncates it, or after ``max_steps`` steps
    (for envs without a time limit, e.g. CliffWalking). Each reset is seeded by
    :func:`episode_seed` from ``seed`` (default: the agent's seed) and the agent's episode
    count. Prints nothing; ``on_episode`` can report progress.
    """
    episodes = check_index("episodes", episodes, 2**63)
    if max_steps is not None:
        max_steps = check_count("max_steps", max_steps)
    observation_start = _discrete_start(env.observation_space, "observation", agent.n_states)
    action_start = _discrete_start(env.action_space, "action", agent.n_actions)
    base_seed = agent.seed if seed is None else check_index("seed", seed, 2**63)
    lengths: list[int] = []
    for index in range(episodes):
        observation, _ = env.reset(seed=episode_seed(base_seed, agent.episodes))
        s = int(observation) - observation_start
        steps, total = 0, 0.0
        while True:
            a = agent.act(s)
            observation, reward, terminated, truncated, _ = env.step(a + action_start)
            s_next = int(observation) - observation_start
            agent.observe(s, a, float(reward), s_next, bool(terminated))
            steps += 1
            total += float(reward)
            if terminated or truncated or steps == max_steps:
                break
            s = s_next
        agent.end_episode()
        lengths.append(steps)
        if on_episode is not None:
            on_episode(index, steps, total)
    return lengths


def _discrete_start(space: gym.Space[Any], what: str, size: int) -> int:
    """The first index of a Discrete ``space`` of ``size`` elements (TypeError/ValueError)."""
    import gymnasium as gym  # where used (see the imports above)

    if not isinstance(space, gym.spaces.Discrete):
        raise TypeError(f"the env's {what} space must be Discrete, got {space}")
    if int(space.n) != size:
        raise ValueError(f"the env has {int(space.n)} {what}s, the agent {size}")
    return int(space.start)
