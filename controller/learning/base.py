"""What every learner shares: the public API, input checks, Q-learning, action selection, state.

Every learner is tabular Q-learning (Watkins) plus something that shapes the choice of action
or adds updates. The public API is the same for all (SPEC.md section 1, issue 2):
``act``, ``greedy``, ``observe``, ``end_episode``, ``save`` and ``state_dict``.

Determinism contract (the durable journal relies on it): ``observe`` and ``end_episode`` are
deterministic functions of the agent's state and their arguments and never draw from the
agent's random generator. Only ``act`` and ``greedy`` draw from it, so a restored snapshot plus
a replay of the journalled transitions (``observe``/``end_episode`` calls in order) and the
random state saved with the last transition reproduce the agent exactly.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar

import msgspec
import numpy as np

from controller.learning.checks import (
    Flag,
    Index,
    Reward,
    check_count,
    check_index,
    check_reward,
)
from controller.learning.model import FloatArray
from controller.learning.state import AgentState, encode_state, write_atomic
from runtime.validation import check_range


class QLearningConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of Q-learning (defaults: the paper's, Sec. IV-D)."""

    gamma: float = 0.8
    """Discount factor, in [0, 1]."""
    alpha: float = 0.8
    """Learning rate of the Q update, in (0, 1]."""
    epsilon: float = 0.1
    """Probability of a uniformly random action in ``act``, in [0, 1]."""

    def __post_init__(self) -> None:
        check_range("gamma", self.gamma, 0.0, 1.0)
        check_range("alpha", self.alpha, 0.0, 1.0, low_open=True)
        check_range("epsilon", self.epsilon, 0.0, 1.0)


class Agent:
    """A tabular learner over ``n_states`` x ``n_actions`` with the shared public API.

    Subclasses set ``name`` and ``config_type`` and may override :meth:`_values`
    (eq. 4's values), :meth:`_learn` (called by ``observe`` after the checks and the Q
    update), :meth:`_finish_episode` and the ``_state_*`` pair that saves their own arrays.
    """

    name: ClassVar[str]
    config_type: ClassVar[type[QLearningConfig]] = QLearningConfig

    def __init__(self, n_states: int, n_actions: int, *, seed: int = 0,
                 goal_states: Iterable[int] | None = None,
                 config: QLearningConfig | None = None) -> None:
        """``goal_states`` is accepted (and checked) by every learner, one API for all; only
        the planning learners use it."""
        self.n_states = check_count("n_states", n_states)
        self.n_actions = check_count("n_actions", n_actions)
        self.seed = check_index("seed", seed, 2**63)
        self.given_goals: tuple[int, ...] | None = None if goal_states is None else tuple(
            check_index("goal state", g, self.n_states) for g in goal_states)
        """The task's goal states, or None to learn them (planning learners)."""
        self.config = config if config is not None else self.config_type()
        if not isinstance(self.config, self.config_type):
            raise TypeError(f"{self.name} needs a {self.config_type.__name__}, "
                            f"got {type(self.config).__name__}")
        self.q: FloatArray = np.zeros((self.n_states, self.n_actions))
        """Action values Q(s, a)."""
        self.episodes = 0
        """Episodes ended so far (calls of :meth:`end_episode`)."""
        self.steps = 0
        """Transitions observed so far."""
        self._rng = np.random.default_rng(self.seed)

    # ------------------------------------------------------------------------ acting

    def policy_values(self, s: Index) -> FloatArray:
        """The values whose argmax is the learned policy at ``s`` (a fresh array)."""
        return self._values(check_index("state", s, self.n_states))

    def _values(self, s: int) -> FloatArray:
        """:meth:`policy_values` of a checked state (Q-learning: ``Q(s, .)``)."""
        return self.q[s].copy()

    def act(self, s: Index) -> int:
        """An exploring action: epsilon-greedy over :meth:`policy_values`, ties at random.

        Draws exactly one uniform number, then either a random action or, on ties only, a
        tie-breaking index: learners with equal values make identical draws.
        """
        values = self.policy_values(s)
        if self._rng.random() < self.config.epsilon:
            return int(self._rng.integers(self.n_actions))
        return self._argmax(values)

    def greedy(self, s: Index) -> int:
        """The learned policy without exploration (eq. 4 with epsilon 0); ties at random.

        Draws from the agent's generator only when several actions tie.
        """
        return self._argmax(self.policy_values(s))

    def _argmax(self, values: FloatArray) -> int:
        best = np.flatnonzero(values == values.max())
        if best.size == 1:
            return int(best[0])
        return int(best[self._rng.integers(best.size)])

    # ------------------------------------------------------------------------ learning

    def observe(self, s: Index, a: Index, r: Reward, s_next: Index, terminated: Flag) -> None:
        """Learn from one transition ``s --a--> s_next`` with reward ``r``.

        ``terminated`` means ``s_next`` ends the episode by the task's rules (no bootstrap
        from it); a time-limit truncation is not a termination. Deterministic, no random
        draws (see the module docstring).
        """
        s = check_index("state", s, self.n_states)
        a = check_index("action", a, self.n_actions)
        s_next = check_index("next state", s_next, self.n_states)
        reward = check_reward(r)
        if not isinstance(terminated, bool | np.bool_):
            raise TypeError(f"terminated must be a bool, got {type(terminated).__name__}")
        done = bool(terminated)
        self.q_update(s, a, reward, s_next, done)
        self.steps += 1
        self._learn(s, a, reward, s_next, done)

    def q_update(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        """``Q(s,a) += alpha [r + gamma max_a' Q(s',a') - Q(s,a)]`` (no bootstrap if terminal)."""
        target = r if terminated else r + self.config.gamma * float(self.q[s_next].max())
        self.q[s, a] += self.config.alpha * (target - self.q[s, a])

    def _learn(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        """Hook after the Q update of a checked transition (Q-learning: nothing more)."""

    def end_episode(self) -> None:
        """Close the current episode (goal reached, failure or time limit). Deterministic."""
        self.episodes += 1
        self._finish_episode()

    def _finish_episode(self) -> None:
        """Hook at the end of an episode (Q-learning: nothing)."""

    # ------------------------------------------------------------------------ state

    @property
    def rng_state(self) -> dict[str, Any]:
        """The random generator's state (JSON-serialisable), e.g. for a journal entry."""
        return dict(self._rng.bit_generator.state)

    @rng_state.setter
    def rng_state(self, state: dict[str, Any]) -> None:
        try:
            self._rng.bit_generator.state = state
        except (TypeError, ValueError, KeyError) as error:
            raise ValueError(f"not a {type(self._rng.bit_generator).__name__} state: "
                             f"{error}") from error

    def state_dict(self) -> AgentState:
        """Everything needed to rebuild this agent exactly (see :func:`agent_from_state`)."""
        meta = {
            "learner": self.name,
            "n_states": self.n_states,
            "n_actions": self.n_actions,
            "seed": self.seed,
            "goal_states": None if self.given_goals is None else list(self.given_goals),
            "config": msgspec.to_builtins(self.config),
            "episodes": self.episodes,
            "steps": self.steps,
            "rng": self.rng_state,
            **self._state_meta(),
        }
        return AgentState(meta=meta, arrays={"q": self.q.copy(), **self._state_arrays()})

    def _state_meta(self) -> dict[str, Any]:
        """Subclass additions to the JSON part of the state."""
        return {}

    def _state_arrays(self) -> dict[str, np.ndarray]:
        """Subclass additions to the array part of the state."""
        return {}

    def _load_state(self, state: AgentState) -> None:
        """Restore counters, Q and the random state; subclasses extend it for their parts."""
        q = state.array("q", np.float64, (self.n_states, self.n_actions))
        if not np.all(np.isfinite(q)):
            raise ValueError("saved Q table holds non-finite values")
        self.q = q.copy()
        self.episodes = check_index("episodes", state.meta.get("episodes"), 2**63)
        self.steps = check_index("steps", state.meta.get("steps"), 2**63)
        self.rng_state = state.meta.get("rng", {})

    def save(self, path: str | Path) -> None:
        """Write the agent to one file, atomically (format: :mod:`controller.learning.state`).

        Read it back with :func:`controller.learning.load_agent`.
        """
        write_atomic(path, encode_state(self.state_dict()))
