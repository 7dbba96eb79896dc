"""Learners for a discrete world: Q-learning, SSPQL (Kwon et al., IROS 2007), an exact-SSP
variant of it, Dyna-Q and prioritized sweeping.

One API for every learner (see README.md beside this file)::

    agent = make_agent("sspql", n_states, n_actions, seed=0, goal_states=None, **params)
    a = agent.act(s)                      # exploring (eq. 4, epsilon-greedy)
    agent.observe(s, a, r, s_next, terminated)
    agent.end_episode()                   # SSPQL replans here by default
    agent.greedy(s)                       # the learned policy (eq. 4, epsilon 0)
    agent.plan.path(s), agent.plan.value(s, a)   # SSPQL's shortest paths and Vssp
    agent.save(path); agent = load_agent(path)
    steps = train(agent, gym_env, episodes, max_steps=None)
"""

from __future__ import annotations

from controller.learning.base import Agent, QLearningConfig
from controller.learning.dyna import DynaQAgent, DynaQConfig
from controller.learning.exact import ExactSSPPlanner, ExactSSPQLAgent, ExactSSPQLConfig
from controller.learning.model import TransitionModel
from controller.learning.planner import Plan, SSPPlanner
from controller.learning.qlearning import QLearningAgent
from controller.learning.registry import (
    LEARNERS,
    agent_from_state,
    learner_config,
    load_agent,
    make_agent,
)
from controller.learning.sspql import SSPAgent, SSPConfig, SSPQLAgent, SSPQLConfig
from controller.learning.state import AgentState, decode_state, encode_state
from controller.learning.sweeping import PrioritizedSweepingAgent, PrioritizedSweepingConfig
from controller.learning.training import episode_seed, train

__all__ = [
    "LEARNERS",
    "Agent",
    "AgentState",
    "DynaQAgent",
    "DynaQConfig",
    "ExactSSPPlanner",
    "ExactSSPQLAgent",
    "ExactSSPQLConfig",
    "Plan",
    "PrioritizedSweepingAgent",
    "PrioritizedSweepingConfig",
    "QLearningAgent",
    "QLearningConfig",
    "SSPAgent",
    "SSPConfig",
    "SSPPlanner",
    "SSPQLAgent",
    "SSPQLConfig",
    "TransitionModel",
    "agent_from_state",
    "decode_state",
    "encode_state",
    "episode_seed",
    "learner_config",
    "load_agent",
    "make_agent",
    "train",
]
