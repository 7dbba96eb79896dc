"""The robot's task and the paper's: each change undone by name, on any config with sections."""

from __future__ import annotations

import pytest

from controller.config import ControllerConfig
from controller.task import presets
from sim.envs import TaskSimConfig


def test_the_paper_task_undoes_every_change_of_the_robot_task() -> None:
    robot = ControllerConfig()
    paper = presets.task_config(robot, "paper")
    assert paper.discretiser.ring_bounds == (0.65, 1.2)
    assert paper.discretiser.turn_failure_reward == 0.0
    assert paper.discretiser.region_a_margin == 0.0
    assert paper.discretiser.approach_step_reward == 0.0
    assert paper.discretiser.approach_shaping == paper.discretiser.turn_shaping == 0.0
    assert paper.discretiser.approach_heading_shaping == 0.0
    assert not (paper.push.stop_on_overshoot or paper.push.stop_on_stall)
    assert not (paper.push.limit_to_expected or paper.push.require_fresh_goal)
    assert not paper.perception.stall_aware and not paper.search.relocalise
    assert presets.task_config(robot, "robot") == robot


def test_one_change_undone_leaves_the_others() -> None:
    config = presets.without(TaskSimConfig(), ["rings"])  # the simulator has no push section
    assert config.discretiser.ring_bounds == (0.65, 1.2)
    assert config.discretiser.turn_failure_reward == -1.0
    assert config.perception.stall_aware


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown task change 'bogus'"):
        presets.without(TaskSimConfig(), ["bogus"])
    with pytest.raises(ValueError, match="task must be one of robot, paper"):
        presets.undone("fast")
