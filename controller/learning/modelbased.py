"""Q-learning with a learned transition model: the base of every model-based learner."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from controller.learning.base import Agent, QLearningConfig
from controller.learning.model import TransitionModel
from controller.learning.state import AgentState

DEFAULT_MU = 1e-6
"""eq. 2's probability of an untried pair, for learners that never read it."""


class ModelAgent(Agent):
    """An :class:`Agent` that counts every transition in one :class:`TransitionModel`."""

    def __init__(self, n_states: int, n_actions: int, *, seed: int = 0,
                 goal_states: Iterable[int] | None = None,
                 config: QLearningConfig | None = None) -> None:
        super().__init__(n_states, n_actions, seed=seed, goal_states=goal_states, config=config)
        self.model = TransitionModel(self.n_states, self.n_actions, mu=self._mu())
        """The learned transition model (eq. 2)."""

    def _mu(self) -> float:
        """``mu`` of the model (eq. 2); learners that plan with it make it a parameter."""
        return DEFAULT_MU

    def _learn(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        self.model.observe(s, a, s_next, r, terminated)

    def expected_target(self, s: int, a: int) -> float:
        """Full backup on the model: ``sum_s' P(s'|s,a) [r + gamma (1 - term) max Q(s')]``.

        ``r`` and ``term`` are the mean reward and termination frequency of ``s -a-> s'``.
        0 for an untried pair.
        """
        outcome = self.model.outcomes(s, a)
        bootstrap = self.config.gamma * (1.0 - outcome.terminal) * self.q[
            outcome.next_state].max(axis=1, initial=-np.inf)
        return float(np.dot(outcome.p, outcome.reward + bootstrap))

    def _state_arrays(self) -> dict[str, np.ndarray]:
        return {**super()._state_arrays(), **self.model.to_arrays()}

    def _load_state(self, state: AgentState) -> None:
        super()._load_state(state)
        self.model = TransitionModel.from_arrays(self.n_states, self.n_actions, state.arrays,
                                                 mu=self._mu())
