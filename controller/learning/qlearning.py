"""Watkins' Q-learning: the paper's baseline, and the base every other learner extends."""

from __future__ import annotations

from controller.learning.base import Agent, QLearningConfig


class QLearningAgent(Agent):
    """Tabular one-step Q-learning, epsilon-greedy; the policy is argmax Q (ties at random).

    It plans nothing, so ``goal_states`` are accepted (one API for every learner) and unused.
    """

    name = "qlearning"
    config_type = QLearningConfig
