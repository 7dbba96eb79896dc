"""The two learned sub-tasks of the task (``approach``: 432 states, ``turn``: 24) and their
learners, made one way for every runner (in-process, the controller node, the benchmarks):
:func:`agent_spec` says what to build, :meth:`~controller.durable.AgentSpec.build` builds it
(a durable learner is restored from the same spec)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from controller.learning import Agent
from controller.task.discretiser import N_TURN_STATES, Discretiser
from controller.task.primitives import Primitive

if TYPE_CHECKING:  # imported where built: reading a configuration (task_params) needs no store
    from controller.durable import AgentSpec

LearnedSubtask = Literal["approach", "turn"]

LEARNED_SUBTASKS: tuple[LearnedSubtask, ...] = ("approach", "turn")
"""The learned sub-tasks, in order, each with its own learner (and directory when durable);
the other sub-tasks (search, push) are rules, counted in ticks rather than learning steps."""

PAPER_PARAMS: dict[str, Any] = {"gamma": 0.8, "alpha": 0.8, "epsilon": 0.1}
"""The paper's Q-function parameters (Sec. IV-D), for every learner."""

SSPQL_PARAMS: dict[str, Any] = {"w_ssp": 1.5, "kappa": 0.25, "omega": 1.0, "replan": 10}
"""SSPQL's own parameters for this task, chosen with ``sspql bench paper --ablation``: the
paper's ``w_ssp``; ``omega`` as the learner's default. ``kappa`` 0.25 rather than 1: the
bonus of eq. 5 still fades with visits, but slowly enough that the planned path keeps
steering while the noisy model is still thin. Replanning every 10 steps rather than only at
an episode's end: here a plan's first hop can keep failing for a whole episode (a forward
drive stopped by a wall leaves the robot in its state; a stale plan keeps choosing it until
the step limit)."""


def task_params(learner: str, **overrides: Any) -> dict[str, Any]:
    """The parameters ``learner`` runs with on this task: the paper's, SSPQL's, then overrides."""
    params = dict(PAPER_PARAMS)
    if learner.startswith("sspql"):
        params.update(SSPQL_PARAMS)
    params.update(overrides)
    return params


def agent_spec(
    subtask: LearnedSubtask,
    learner: str,
    *,
    seed: int,
    discretiser: Discretiser | None = None,
    **params: Any,
) -> AgentSpec:
    """The learner ``learner`` of ``subtask`` with the task's parameters (``params`` over
    them, :func:`task_params`) over the sub-task's states and goals: approach, every state of
    ``discretiser`` (default: the robot's), goals region "A"; turn, the 24 states of "A",
    goals facing the goal."""
    from controller.durable import AgentSpec  # where used (see the imports above)

    if subtask == "approach":
        states = discretiser or Discretiser()
        n_states, goals = states.n_states, states.approach_goal_states()
    elif subtask == "turn":
        n_states, goals = N_TURN_STATES, Discretiser.turn_goal_states()
    else:
        raise ValueError(f"subtask must be one of {LEARNED_SUBTASKS}, got {subtask!r}")
    return AgentSpec(learner, n_states, len(Primitive), seed=seed, goal_states=goals,
                     params=task_params(learner, **params))


def make_approach_agent(
    learner: str, *, seed: int, discretiser: Discretiser | None = None, **params: Any
) -> Agent:
    """A fresh learner for ``approach`` (:func:`agent_spec`)."""
    return agent_spec("approach", learner, seed=seed, discretiser=discretiser, **params).build()


def make_turn_agent(learner: str, *, seed: int, **params: Any) -> Agent:
    """A fresh learner for ``turn`` (:func:`agent_spec`)."""
    return agent_spec("turn", learner, seed=seed, **params).build()
