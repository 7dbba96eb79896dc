"""The learner registry: make an agent by name, or rebuild one from a saved state."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, overload

import msgspec
import numpy as np

from controller.learning.base import Agent, QLearningConfig
from controller.learning.checks import check_count, check_index
from controller.learning.dyna import DynaQAgent
from controller.learning.exact import ExactSSPQLAgent
from controller.learning.qlearning import QLearningAgent
from controller.learning.sspql import SSPQLAgent
from controller.learning.state import AgentState, decode_state
from controller.learning.sweeping import PrioritizedSweepingAgent

LEARNERS: dict[str, type[Agent]] = {cls.name: cls for cls in (
    QLearningAgent, SSPQLAgent, ExactSSPQLAgent, DynaQAgent, PrioritizedSweepingAgent)}
"""Learner name -> agent class. Each class's ``config_type`` lists its parameters."""


def learner_config(name: str, **params: Any) -> QLearningConfig:
    """The validated config of learner ``name``: ValueError naming an unknown learner or
    parameter, or a bad value."""
    cls = _learner(name)
    fields = cls.config_type.__struct_fields__
    unknown = sorted(set(params) - set(fields))
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} for learner {name!r}; "
                         f"its parameters are {', '.join(sorted(fields))}")
    try:
        return msgspec.convert({k: _plain(v) for k, v in params.items()}, cls.config_type)
    except msgspec.ValidationError as error:
        raise ValueError(f"learner {name!r}: {error}") from error


@overload
def make_agent(name: Literal["qlearning"], n_states: int, n_actions: int, *, seed: int = 0,
               goal_states: Iterable[int] | None = None, **params: Any) -> QLearningAgent: ...
@overload
def make_agent(name: Literal["sspql"], n_states: int, n_actions: int, *, seed: int = 0,
               goal_states: Iterable[int] | None = None, **params: Any) -> SSPQLAgent: ...
@overload
def make_agent(name: Literal["sspql_exact"], n_states: int, n_actions: int, *, seed: int = 0,
               goal_states: Iterable[int] | None = None, **params: Any) -> ExactSSPQLAgent: ...
@overload
def make_agent(name: Literal["dyna_q"], n_states: int, n_actions: int, *, seed: int = 0,
               goal_states: Iterable[int] | None = None, **params: Any) -> DynaQAgent: ...
@overload
def make_agent(name: Literal["prioritized_sweeping"], n_states: int, n_actions: int, *,
               seed: int = 0, goal_states: Iterable[int] | None = None,
               **params: Any) -> PrioritizedSweepingAgent: ...
@overload
def make_agent(name: str, n_states: int, n_actions: int, *, seed: int = 0,
               goal_states: Iterable[int] | None = None, **params: Any) -> Agent: ...
def make_agent(name: str, n_states: int, n_actions: int, *, seed: int = 0,
               goal_states: Iterable[int] | None = None, **params: Any) -> Agent:
    """A new agent of learner ``name`` (see :data:`LEARNERS`) with the given parameters.

    ``params`` are the fields of the learner's config (``LEARNERS[name].config_type``);
    an unknown name or parameter, or a bad value, is a ValueError naming it.
    """
    config = learner_config(name, **params)
    return LEARNERS[name](check_count("n_states", n_states),
                          check_count("n_actions", n_actions), seed=seed,
                          goal_states=goal_states, config=config)


def agent_from_state(state: AgentState) -> Agent:
    """Rebuild the agent :meth:`Agent.state_dict` described, exactly (Q, model, plan, RNG).

    Any inconsistency in ``state`` is a ValueError naming it.
    """
    try:
        return _from_state(state)
    except (TypeError, KeyError) as error:
        raise ValueError(f"malformed agent state: {error}") from error


def _from_state(state: AgentState) -> Agent:
    meta = state.meta
    name = meta.get("learner")
    if not isinstance(name, str):
        raise ValueError("agent state names no learner")
    config = meta.get("config")
    if not isinstance(config, Mapping):
        raise ValueError("agent state has no config")
    goal_states = meta.get("goal_states")
    if goal_states is not None and not isinstance(goal_states, list):
        raise ValueError("agent state's goal_states must be a list or null")
    agent = make_agent(name, check_count("n_states", meta.get("n_states")),
                       check_count("n_actions", meta.get("n_actions")),
                       seed=check_index("seed", meta.get("seed"), 2**63),
                       goal_states=goal_states, **config)
    agent._load_state(state)
    return agent


def load_agent(path: str | Path) -> Agent:
    """Read an agent written by :meth:`Agent.save`; ValueError if the file is not one."""
    return agent_from_state(decode_state(Path(path).read_bytes()))


def _learner(name: str) -> type[Agent]:
    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}; known learners: {', '.join(LEARNERS)}")
    return LEARNERS[name]


def _plain(value: Any) -> Any:
    """NumPy scalars and arrays as Python builtins, so msgspec can check them."""
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    return value
