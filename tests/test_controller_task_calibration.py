"""CalibratedOdometry and ``sspql bench calibrate``: the base's systematic odometry errors,
measured once and corrected every tick."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from bench import calibrate
from controller.task import presets
from controller.task.calibration import SIMULATED_BASE, CalibratedOdometry, OdometryCalibration
from controller.task.config import TaskSections
from controller.task.perception import Perception, PerceptionConfig
from interfaces.messages import Odometry
from sim.world import ActuatorBias, Pose, WheelSlip, World, WorldConfig

BIAS = ActuatorBias(
    turn_gain_ccw=1.08, turn_gain_cw=0.95, forward_gain=0.93, backward_gain=1.04, yaw_drift=-0.08
)
CALIBRATION = OdometryCalibration(
    forward_gain=0.93,
    backward_gain=1.04,
    turn_gain_ccw=1.08,
    turn_gain_cw=0.95,
    yaw_per_metre=-0.08,
)
"""A base with errors unlike the simulator's default, and its exact calibration."""


def errors(world: World, calibration: OdometryCalibration) -> tuple[float, float, float, float]:
    """Drive a square-ish course both ways; (raw, calibrated) position (m) and heading (rad)
    errors against the truth at its end."""
    world.reset(robot=Pose(1.0, 1.0, 0.0), box=Pose(4.6, 3.6, 0.0), seed=3)
    calibrated = CalibratedOdometry(calibration)
    calibrated.update(world.odometry())
    course = [(0.15, 0.0, 40), (0.0, 0.8, 20), (0.1, 0.3, 30), (-0.15, 0.0, 15), (0.0, -0.8, 25)]
    for linear, angular, ticks in course:
        for _ in range(ticks):
            world.step(linear, angular)
            raw = world.odometry()
            fixed = calibrated.update(raw)
    truth = world.robot
    return (
        math.hypot(raw.x - truth.x, raw.y - truth.y),
        abs(math.remainder(raw.theta - truth.theta, 2 * math.pi)),
        math.hypot(fixed.x - truth.x, fixed.y - truth.y),
        abs(math.remainder(fixed.theta - truth.theta, 2 * math.pi)),
    )


def test_the_exact_calibration_tracks_a_slip_free_base_to_the_millimetre() -> None:
    world = World(WorldConfig(actuator=BIAS, slip=WheelSlip(0.0, 0.0, 0.0), floor_patches=()))
    raw_position, raw_heading, position, heading = errors(world, CALIBRATION)
    assert raw_position > 0.03 and raw_heading > 0.1
    assert position < 1e-3 and heading < 1e-3


def test_the_identity_calibration_returns_the_odometry_unchanged() -> None:
    odom = Odometry(x=1.0, y=2.0, theta=0.3, linear=0.1, angular=-0.2, stamp=4.0)
    calibrated = CalibratedOdometry()
    assert calibrated.update(odom) is odom
    assert OdometryCalibration().identity and not SIMULATED_BASE.identity


def test_perception_acts_on_the_calibrated_pose_and_the_paper_task_on_the_raw() -> None:
    first = Odometry(x=0.0, y=0.0, theta=0.0, linear=0.1, angular=0.0, stamp=0.0)
    second = Odometry(x=1.0, y=0.0, theta=0.0, linear=0.1, angular=0.0, stamp=10.0)
    robot = Perception(PerceptionConfig())
    robot.update(first)
    moved = robot.update(second)
    assert moved.x == pytest.approx(SIMULATED_BASE.forward_gain, abs=1e-3)
    assert moved.theta == pytest.approx(SIMULATED_BASE.yaw_per_metre * moved.x, abs=1e-3)
    paper = Perception(presets.task_config(TaskSections(), "paper").perception)
    paper.update(first)
    assert paper.update(second) is second


def test_bench_calibrate_recovers_a_base_s_errors_through_its_slip() -> None:
    values = calibrate.measure(8, seed=0, world_config=WorldConfig(actuator=BIAS))
    table = calibrate.report(values, CALIBRATION)
    for name, row in table.items():
        assert row["low"] <= row["used"] <= row["high"], (name, row)
        assert abs(row["mean"] - row["used"]) < 0.03, (name, row)


def test_bench_calibrate_checks_the_default_against_the_simulated_base(tmp_path: Path) -> None:
    assert calibrate.main(["--runs", "6", "--tolerance", "0.03", "--out", str(tmp_path)]) == 0
    written = json.loads((tmp_path / "calibration.json").read_text())
    assert written["runs"] == 6
    assert written["fields"]["turn_gain_ccw"]["mean"] == pytest.approx(1.05, abs=0.03)
    # A base the default does not fit fails the check.
    assert calibrate.main(["--runs", "6", "--tolerance", "0.0001"]) == 1


def test_a_pose_between_updates_is_corrected_as_the_next_update_will_be() -> None:
    """Where a primitive starts (the learned sub-tasks' envs ask between two updates) is in
    the estimates' frame: calibrated as the next update will calibrate it."""
    perception = Perception()
    perception.update(Odometry(x=0.0, y=0.0, theta=0.0, linear=0.1, angular=0.2, stamp=0.0))
    ahead = Odometry(x=0.5, y=0.1, theta=0.4, linear=0.1, angular=0.2, stamp=5.0)
    peeked = perception.corrected(ahead)
    assert (peeked.x, peeked.y) != (ahead.x, ahead.y)
    assert peeked == perception.update(ahead)
