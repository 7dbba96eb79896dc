"""The paper's task and the robot's: every change the robot's task makes, by name.

The robot's task is the default of every config struct. Each entry of :data:`CHANGES` is one
change from the paper's task (SPEC section 2), given as the config values that undo it; the
paper's task is all of them undone (``"paper"``). ``controller/task/README.md`` gives each
change's reason and its effect measured by ``sspql bench paper --ablation``. The learning
algorithms are the same in both: only the task around them differs.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, TypeVar

import msgspec

from controller.task.calibration import IDENTITY
from controller.task.config import TaskSections

CHANGES: dict[str, dict[str, dict[str, Any]]] = {
    "rings": {"discretiser": {"ring_bounds": (0.65, 1.2)}},
    "turn_penalty": {"discretiser": {"turn_failure_reward": 0.0}},
    "hysteresis": {"discretiser": {"region_a_margin": 0.0}},
    "turn_shaping": {"discretiser": {"turn_shaping": 0.0}},
    "step_cost": {"discretiser": {"approach_step_reward": 0.0}},
    "heading_shaping": {"discretiser": {"approach_heading_shaping": 0.0}},
    "push_checks": {
        "push": {"stop_on_overshoot": False, "stop_on_stall": False, "limit_to_expected": False}
    },
    "fresh_goal": {"push": {"require_fresh_goal": False}},
    "staged_push": {"push": {"staged": False}},
    "sidestep": {"push": {"sidestep": 0.0}},
    "sight_first": {"push": {"sight_first": False}},
    "line_up": {"push": {"line_up": False}},
    "stall_odometry": {"perception": {"stall_aware": False}},
    "calibration": {"perception": {"calibration": IDENTITY}},
    "relocalise": {"search": {"relocalise": False}},
    "bounded_look": {"search": {"bounded_look": False}},
    "glance": {"search": {"glance": False}},
}
"""Per change of the robot's task: section -> field -> the paper's value.

- ``rings``: ring 0 of 0.8 m (not 0.65), so one forward step need not leave region "A";
- ``turn_penalty``: leaving "A" during ``turn`` pays -1 (not 0);
- ``hysteresis``: during ``turn`` "A" is left only 0.15 m beyond its edge (not at it);
- ``turn_shaping``: potential-based shaping of ``turn`` (a gradient over the heading to the
  goal);
- ``step_cost``: every ``approach`` step that does not reach "A" pays -0.02 (not 0);
- ``heading_shaping``: a potential of ``approach`` over the heading sectors between the
  robot's heading and the way round the box to "A" (turns get a gradient);
- ``push_checks``: the push stops and checks on overshoot, stall and overtime;
- ``fresh_goal``: the push starts only towards a goal estimate that is still certain;
- ``staged_push``: a long push stops part-way to sight the goal again;
- ``sidestep``: the check steps aside to see the goal past the box;
- ``sight_first``: a push towards an uncertain goal estimate first sights the goal;
- ``line_up``: a push begun out of line first drives behind the box on the box-goal line;
- ``stall_odometry``: odometry that the sonars contradict is taken back;
- ``calibration``: odometry is corrected by the base's measured calibration (not raw);
- ``relocalise``: approach searches again when its estimates have gone stale;
- ``bounded_look``: such a look ends after one revolution, at most one per learning step;
- ``glance``: such a look turns straight to the estimates it needs, not right round.
"""

TASKS = ("robot", "paper")
"""The named task configurations: the robot's (every change) and the paper's (none)."""

C = TypeVar("C", bound=TaskSections)


def undone(task: str) -> tuple[str, ...]:
    """The changes a named task configuration undoes: none for "robot", all for "paper"."""
    if task == "robot":
        return ()
    if task == "paper":
        return tuple(CHANGES)
    raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")


def without(config: C, changes: Iterable[str]) -> C:
    """``config`` (the task's sections, as the controller's or the simulator's configuration
    extends them) with ``changes`` undone; sections it lacks (the simulator runs no push) are
    skipped."""
    for name in changes:
        if name not in CHANGES:
            raise ValueError(f"unknown task change {name!r} (known: {', '.join(CHANGES)})")
        for section, values in CHANGES[name].items():
            part = getattr(config, section, None)
            if part is not None:
                config = msgspec.structs.replace(
                    config, **{section: msgspec.structs.replace(part, **values)}
                )
    return config


def task_config(config: C, task: str) -> C:
    """``config`` as the named task configuration ("robot" or "paper") has it."""
    return without(config, undone(task))
