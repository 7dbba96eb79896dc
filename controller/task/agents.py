"""The two learners of the task (``approach``: 432 states, ``turn``: 24), made one way for
every runner (in-process, the controller node, the paper bench)."""

from __future__ import annotations

from typing import Any

from controller.learning import Agent, make_agent
from controller.task.discretiser import N_TURN_STATES, Discretiser
from controller.task.primitives import Primitive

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


def make_approach_agent(
    learner: str, *, seed: int, discretiser: Discretiser | None = None, **params: Any
) -> Agent:
    """A learner for ``approach``: one state per id of the discretiser, goals region "A"."""
    discretiser = discretiser or Discretiser()
    return make_agent(
        learner,
        discretiser.n_states,
        len(Primitive),
        seed=seed,
        goal_states=discretiser.approach_goal_states(),
        **task_params(learner, **params),
    )


def make_turn_agent(learner: str, *, seed: int, **params: Any) -> Agent:
    """A learner for ``turn``: the 24 states of region "A", goals facing the goal."""
    return make_agent(
        learner,
        N_TURN_STATES,
        len(Primitive),
        seed=seed,
        goal_states=Discretiser.turn_goal_states(),
        **task_params(learner, **params),
    )
