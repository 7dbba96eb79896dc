"""Prioritized sweeping (Moore & Atkeson 1993) on the shared learned model.

After each real step (Q update, count update) the pair's Bellman error under the model,
``|E[r + gamma max Q(s')] - Q(s, a)|``, enters a priority queue if it exceeds ``theta``. Then up
to ``n_backups`` pairs are popped, largest error first, and given a full expected backup on the
model; each backup queues the predecessors of its state whose error now exceeds ``theta``.

The queue is a binary heap of ``(-priority, pair)`` with lazy deletion: equal priorities pop
lowest pair first, so the order depends only on the queue's contents, which are saved with the
agent. No randomness: ``observe`` stays deterministic.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable

import numpy as np

from controller.learning.base import QLearningConfig
from controller.learning.modelbased import ModelAgent
from controller.learning.state import AgentState
from runtime.validation import check_range


class PrioritizedSweepingConfig(QLearningConfig, frozen=True, kw_only=True,
                                forbid_unknown_fields=True):
    """Parameters of prioritized sweeping (gamma, alpha, epsilon as the other learners)."""

    n_backups: int = 10
    """Full backups per real step, >= 0; Moore & Atkeson's experiments used about 10."""
    theta: float = 1e-4
    """Smallest Bellman error worth queueing, >= 0."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_backups < 0:
            raise ValueError(f"n_backups must be >= 0, got {self.n_backups}")
        check_range("theta", self.theta, 0.0, float("inf"))


class PrioritizedSweepingAgent(ModelAgent):
    """Prioritized sweeping with full expected backups; the policy is argmax Q."""

    name = "prioritized_sweeping"
    config: PrioritizedSweepingConfig
    config_type = PrioritizedSweepingConfig

    def __init__(self, n_states: int, n_actions: int, *, seed: int = 0,
                 goal_states: Iterable[int] | None = None,
                 config: PrioritizedSweepingConfig | None = None) -> None:
        super().__init__(n_states, n_actions, seed=seed, goal_states=goal_states, config=config)
        self._priority: dict[int, float] = {}  # queued pair s * A + a -> its priority
        self._heap: list[tuple[float, int]] = []

    def _learn(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        super()._learn(s, a, r, s_next, terminated)
        self._queue(s, a)
        for _ in range(self.config.n_backups):
            pair = self._pop()
            if pair is None:
                return
            state, action = divmod(pair, self.n_actions)
            self.q[state, action] = self.expected_target(state, action)
            before, actions = self.model.predecessors(state)
            for s_before, a_before in zip(before.tolist(), actions.tolist(), strict=True):
                self._queue(s_before, a_before)

    def _queue(self, s: int, a: int) -> None:
        """Queue ``(s, a)`` if its Bellman error exceeds theta (keeping the larger priority)."""
        error = abs(self.expected_target(s, a) - float(self.q[s, a]))
        pair = s * self.n_actions + a
        if error > self.config.theta and error > self._priority.get(pair, -1.0):
            self._priority[pair] = error
            heapq.heappush(self._heap, (-error, pair))

    def _pop(self) -> int | None:
        """The queued pair with the largest priority (lowest pair on ties), or None."""
        while self._heap:
            negative, pair = heapq.heappop(self._heap)
            if self._priority.get(pair) == -negative:
                del self._priority[pair]
                return pair
        return None

    def _state_arrays(self) -> dict[str, np.ndarray]:
        pairs = sorted(self._priority)
        return {**super()._state_arrays(),
                "queue_pairs": np.array(pairs, dtype=np.int64),
                "queue_priorities": np.array([self._priority[p] for p in pairs],
                                             dtype=np.float64)}

    def _load_state(self, state: AgentState) -> None:
        super()._load_state(state)
        pairs = state.vector("queue_pairs", np.int64)
        priorities = state.array("queue_priorities", np.float64, pairs.shape)
        if pairs.size and (pairs.min() < 0 or pairs.max() >= self.n_states * self.n_actions
                     or not np.all(priorities > 0)):
            raise ValueError("saved sweeping queue is out of range")
        self._priority = dict(zip(pairs.tolist(), priorities.tolist(), strict=True))
        self._heap = [(-p, pair) for pair, p in self._priority.items()]
        heapq.heapify(self._heap)
