"""The goal states an SSP planner plans toward: given by the task, or learned (SPEC "Goals")."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

import numpy as np

from controller.learning.checks import check_index
from controller.learning.model import IntArray

GoalRule = Literal["positive", "terminal"]


class GoalSet:
    """A fixed set of goal states, or one learned from terminating transitions.

    Learned (``given`` None): a state becomes a goal when a transition into it terminates the
    episode with a positive reward (rule ``"positive"``) or terminates it at all
    (``"terminal"``). Goals are never forgotten.
    """

    def __init__(self, n_states: int, given: Iterable[int] | None = None, *,
                 rule: GoalRule = "positive") -> None:
        self.learned = given is None
        self.rule: GoalRule = rule
        self._is_goal = np.zeros(n_states, dtype=bool)
        if given is not None:
            indices = [check_index("goal state", g, n_states) for g in given]
            if not indices:
                raise ValueError("goal_states is empty: name at least one goal state, or pass "
                                 "None to learn them")
            self._is_goal[indices] = True

    @property
    def states(self) -> IntArray:
        """The goal states, sorted."""
        return np.flatnonzero(self._is_goal).astype(np.int64)

    def observe(self, r: float, s_next: int, terminated: bool) -> bool:
        """Learn from one transition; True when it made ``s_next`` a new goal."""
        if (not self.learned or not terminated or self._is_goal[s_next]
                or (self.rule == "positive" and r <= 0.0)):
            return False
        self._is_goal[s_next] = True
        return True

    def to_array(self) -> np.ndarray:
        """The goal indicator, one bool per state (for saving)."""
        return self._is_goal.copy()

    def load_array(self, is_goal: np.ndarray) -> None:
        """Restore learned goals saved by :meth:`to_array` (fixed goals must match)."""
        if not self.learned and not np.array_equal(is_goal, self._is_goal):
            raise ValueError("saved goal states differ from the agent's fixed goal states")
        self._is_goal = is_goal.copy()
