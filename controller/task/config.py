"""The task's configuration sections, defined once for every runner of the task.

:class:`TaskSections` holds the parts the robot's controller and the in-process simulator
configure alike (states and rewards, perception, motion primitives, the sonar guard, the
search); ``controller.config.ControllerConfig`` and ``sim.envs.TaskSimConfig`` extend it, so
the sections stay fields of their own table (``[controller.search]`` in a deployment file)
and :func:`controller.task.presets.without` undoes a named change on either.
"""

from __future__ import annotations

import msgspec

from controller.task.discretiser import DiscretiserConfig
from controller.task.perception import PerceptionConfig
from controller.task.primitives import GuardConfig, PrimitiveConfig
from controller.task.rules import SearchConfig


class TaskSections(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The task's sections every runner of it configures (SI units, as each section says).

    ``discretiser``: states and rewards; ``perception``: the blob and object noise models;
    ``primitives``: the motion primitives; ``guard``: the sonar guard of the drives;
    ``search``: the rule that locates box and goal.
    """

    discretiser: DiscretiserConfig = DiscretiserConfig()
    perception: PerceptionConfig = PerceptionConfig()
    primitives: PrimitiveConfig = PrimitiveConfig()
    guard: GuardConfig = GuardConfig()
    search: SearchConfig = SearchConfig()
