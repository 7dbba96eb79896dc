"""SSPQL (Kwon et al., IROS 2007; SPEC.md section 1): Q-learning steered by stochastic
shortest paths on a learned model.

Every step: the Q update and the count update (Fig. 4). When an episode ends (the ``replan``
option also allows every step or every k steps) the planner recomputes every state's shortest
path to the goals and its SSP value. Actions maximise eq. 4,
``Q(s, a) + w(s, a) * Vssp(s, a)`` with ``w(s, a) = w_ssp * max(1, N(s, a)) ** -kappa`` (eq. 5),
epsilon-greedy for ``act`` and with epsilon 0 for ``greedy``: the bonus belongs to the policy.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable
from typing import Protocol

import numpy as np
import numpy.typing as npt

from controller.learning.base import QLearningConfig
from controller.learning.goals import GoalRule, GoalSet
from controller.learning.model import FloatArray, TransitionModel
from controller.learning.modelbased import ModelAgent
from controller.learning.planner import Plan, SSPPlanner
from controller.learning.state import AgentState
from runtime.validation import check_range


class SSPConfig(QLearningConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters shared by the learners with an SSP bonus (defaults and why in README.md)."""

    w_ssp: float = 1.5
    """Scale of the bonus (eq. 5), >= 0; the paper's value. 0 makes the learner Q-learning."""
    kappa: float = 0.5
    """Decay exponent of the bonus with visits (eq. 5), >= 0 (0: the bonus never fades).

    0.5 measured best of {0.5, 1, 2} on Taxi-v4 (see README.md) and still fades to 0."""
    mu: float = 1e-6
    """P(s'|s, a) of an untried pair (eq. 2), in (0, 1)."""
    action_costs: float | tuple[float, ...] = 1.0
    """Cost of each action (one value for all, or one per action), > 0: eq. 1's cost(s, s')."""
    replan: str | int = "episode"
    """When to replan: "episode" (at every episode end, as Fig. 4), "step", or every k steps."""
    goal_rule: GoalRule = "positive"
    """How goals are learned when the task gives none: positive-reward or any termination."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("w_ssp", self.w_ssp, 0.0, math.inf)
        check_range("kappa", self.kappa, 0.0, math.inf)
        if not 0.0 < self.mu < 1.0:
            raise ValueError(f"mu must be in (0, 1), got {self.mu}")
        costs = self.action_costs if isinstance(self.action_costs, tuple) else (
            self.action_costs,)
        if not costs or not all(math.isfinite(c) and c > 0.0 for c in costs):
            raise ValueError(f"action_costs must be positive and finite, got {self.action_costs}")
        if not (self.replan in ("episode", "step")
                or (isinstance(self.replan, int) and self.replan >= 1)):
            raise ValueError(f'replan must be "episode", "step" or an int >= 1, '
                             f"got {self.replan!r}")


class SSPQLConfig(SSPConfig, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of SSPQL (the paper's gamma, alpha, epsilon and w_ssp as defaults)."""

    omega: float = 1.0
    """Weight of uncertainty in the edge cost (eq. 1), >= 0; 0 is plain Dijkstra."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("omega", self.omega, 0.0, math.inf)


class Planner(Protocol):
    """What the SSP agents need of a planner."""

    def plan(self, model: TransitionModel, goals: npt.ArrayLike) -> Plan:
        """Every state's plan toward ``goals`` under ``model``."""
        ...


class SSPAgent(ModelAgent, ABC):
    """Q-learning with the eq. 4 bonus from some planner's plan (base of sspql, sspql_exact)."""

    config: SSPConfig
    config_type = SSPConfig

    def __init__(self, n_states: int, n_actions: int, *, seed: int = 0,
                 goal_states: Iterable[int] | None = None,
                 config: SSPConfig | None = None) -> None:
        super().__init__(n_states, n_actions, seed=seed, goal_states=goal_states, config=config)
        self.action_costs = _per_action(self.config.action_costs, self.n_actions)
        self.goals = GoalSet(self.n_states, self.given_goals, rule=self.config.goal_rule)
        """The goal states planned toward (given, or learned)."""
        self.plan = Plan.empty(self.n_states)
        """The plan of the last replan (paths, costs, Vssp)."""
        self._planner = self._make_planner()

    @abstractmethod
    def _make_planner(self) -> Planner:
        """The planner this learner's bonus comes from (faithful Dijkstra or exact SSP)."""

    def _mu(self) -> float:
        return self.config.mu

    # ------------------------------------------------------------------------ acting

    def bonus_weight(self, s: int, a: int) -> float:
        """``w(s, a) = w_ssp * max(1, N(s, a)) ** -kappa`` (eq. 5)."""
        visits = max(1, int(self.model.visits[s, a]))
        return self.config.w_ssp * visits ** -self.config.kappa

    def _values(self, s: int) -> FloatArray:
        """Eq. 4 without exploration: ``Q(s, .) + w(s, .) * Vssp(s, .)``."""
        values = super()._values(s)
        a = int(self.plan.first_action[s])
        if a >= 0:
            values[a] += self.bonus_weight(s, a) * self.plan.value(s, a)
        return values

    # ------------------------------------------------------------------------ learning

    def _learn(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        super()._learn(s, a, r, s_next, terminated)
        self.goals.observe(r, s_next, terminated)
        replan = self.config.replan
        if replan == "step" or (isinstance(replan, int) and self.steps % replan == 0):
            self.replan()

    def _finish_episode(self) -> None:
        if self.config.replan == "episode":
            self.replan()

    def replan(self) -> None:
        """Recompute the plan from the current model and goals (deterministic)."""
        self.plan = self._planner.plan(self.model, self.goals.states)

    # ------------------------------------------------------------------------ state

    def _state_arrays(self) -> dict[str, np.ndarray]:
        return {**super()._state_arrays(), "goals": self.goals.to_array(),
                **self.plan.to_arrays()}

    def _load_state(self, state: AgentState) -> None:
        super()._load_state(state)
        self.goals.load_array(state.array("goals", np.bool_, (self.n_states,)))
        self.plan = Plan.from_arrays(self.n_states, self.n_actions, state.arrays)
        self._planner = self._make_planner()


class SSPQLAgent(SSPAgent):
    """The paper's SSPQL: the bonus comes from one Dijkstra SSP (eqs. 1 and 3)."""

    name = "sspql"
    config: SSPQLConfig
    config_type = SSPQLConfig

    def _make_planner(self) -> Planner:
        return SSPPlanner(self.n_states, self.n_actions, omega=self.config.omega,
                          action_costs=self.action_costs)


def _per_action(costs: float | tuple[float, ...], n_actions: int) -> FloatArray:
    """Action costs as one float per action (a single value applies to all)."""
    if isinstance(costs, tuple):
        if len(costs) != n_actions:
            raise ValueError(f"action_costs has {len(costs)} entries, expected {n_actions} "
                             "(one per action)")
        return np.array(costs, dtype=np.float64)
    return np.full(n_actions, float(costs))

