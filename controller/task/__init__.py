"""The box-pushing task: task frame, states, motion primitives, perception and the sub-tasks."""

from controller.task.agents import (
    PAPER_PARAMS,
    SSPQL_PARAMS,
    make_approach_agent,
    make_turn_agent,
    task_params,
)
from controller.task.behaviour import (
    Agent,
    BoxPushTask,
    EpisodeEnd,
    Subtask,
    TaskConfig,
    Transition,
)
from controller.task.config import TaskSections
from controller.task.discretiser import (
    N_TURN_STATES,
    Discretiser,
    DiscretiserConfig,
    Outcome,
    StateParts,
)
from controller.task.frame import TaskFrame, wrap_angle
from controller.task.perception import Estimate, Perception, PerceptionConfig
from controller.task.primitives import (
    GuardConfig,
    Primitive,
    PrimitiveConfig,
    PrimitiveExecutor,
    SonarGuard,
)
from controller.task.rules import PushConfig, PushOutcome, PushRule, SearchConfig, SearchRule

__all__ = [
    "N_TURN_STATES",
    "PAPER_PARAMS",
    "SSPQL_PARAMS",
    "Agent",
    "BoxPushTask",
    "Discretiser",
    "DiscretiserConfig",
    "EpisodeEnd",
    "Estimate",
    "GuardConfig",
    "Outcome",
    "Perception",
    "PerceptionConfig",
    "Primitive",
    "PrimitiveConfig",
    "PrimitiveExecutor",
    "PushConfig",
    "PushOutcome",
    "PushRule",
    "SearchConfig",
    "SearchRule",
    "SonarGuard",
    "StateParts",
    "Subtask",
    "TaskConfig",
    "TaskSections",
    "TaskFrame",
    "Transition",
    "make_approach_agent",
    "make_turn_agent",
    "task_params",
    "wrap_angle",
]
