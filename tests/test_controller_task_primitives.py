"""Motion primitives: closed loop on odometry, run to completion, give up when blocked."""

from __future__ import annotations

import math

import pytest

from controller.task.frame import wrap_angle
from controller.task.primitives import (
    GuardConfig,
    Primitive,
    PrimitiveConfig,
    PrimitiveExecutor,
    SonarGuard,
)
from interfaces.messages import Odometry, SonarGeometry, SonarScan
from sim.world import ActuatorBias, Pose, WheelSlip, World, WorldConfig

NOISE_FREE = WorldConfig(
    actuator=ActuatorBias(1.0, 1.0, 1.0, 1.0, 0.0),
    slip=WheelSlip(0.0, 0.0, 0.0),
    floor_patches=(),
)


def run(executor: PrimitiveExecutor, world: World, primitive: Primitive) -> int:
    """Run one primitive to completion in ``world``; returns the ticks it took."""
    executor.start(primitive, world.odometry())
    for ticks in range(1, 200):
        command = executor.update(world.odometry())
        if executor.done:
            return ticks
        world.step(command.linear, command.angular)
    raise AssertionError("primitive never finished")


@pytest.mark.parametrize(
    ("primitive", "distance", "turn"),
    [
        (Primitive.FORWARD, 0.3, 0.0),
        (Primitive.BACKWARD, -0.2, 0.0),
        (Primitive.TURN_LEFT, 0.0, math.radians(30)),
        (Primitive.TURN_RIGHT, 0.0, math.radians(-25)),
    ],
)
def test_primitives_reach_their_targets_on_a_noise_free_world(
    primitive: Primitive, distance: float, turn: float
) -> None:
    world = World(NOISE_FREE, seed=0)
    world.reset(robot=Pose(1.0, 1.0, 0.5), box=Pose(4.0, 3.0, 0.0))
    executor = PrimitiveExecutor()
    ticks = run(executor, world, primitive)
    end = world.robot
    assert not executor.timed_out
    assert ticks < 40
    along = (end.x - 1.0) * math.cos(0.5) + (end.y - 1.0) * math.sin(0.5)
    assert along == pytest.approx(distance, abs=0.011)
    assert wrap_angle(end.theta - 0.5) == pytest.approx(turn, abs=math.radians(2.1))


def test_heading_is_held_while_driving() -> None:
    """A yaw disturbance the encoders see is steered out while driving straight."""
    x = y = theta = t = 0.0
    executor = PrimitiveExecutor()
    executor.start(
        Primitive.FORWARD, Odometry(x=0.0, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=0.0)
    )
    worst = 0.0
    while not executor.done:
        command = executor.update(Odometry(x=x, y=y, theta=theta, linear=0.0, angular=0.0, stamp=t))
        theta += (command.angular + 0.2) * 0.1  # the base drifts left at 0.2 rad/s
        x += command.linear * 0.1 * math.cos(theta)
        y += command.linear * 0.1 * math.sin(theta)
        t += 0.1
        worst = max(worst, abs(theta))
    assert not executor.timed_out
    assert worst < 0.2 / PrimitiveConfig().heading_gain + 0.03  # steady-state error of the P-law
    assert x == pytest.approx(0.3, abs=0.015)


class StalledBase:
    """Odometry of a base whose encoders stop at a wall x = ``wall`` (no progress past it)."""

    def __init__(self, wall: float) -> None:
        self.wall, self.x, self.t = wall, 0.0, 0.0

    def odom(self) -> Odometry:
        return Odometry(x=self.x, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=self.t)

    def step(self, linear: float) -> None:
        self.x = min(self.x + linear * 0.1, self.wall)
        self.t += 0.1


def test_forward_times_out_against_a_wall() -> None:
    base = StalledBase(wall=0.1)
    executor = PrimitiveExecutor(PrimitiveConfig(stall_window=0.5))
    executor.start(Primitive.FORWARD, base.odom())
    for _ in range(100):
        command = executor.update(base.odom())
        if executor.done:
            break
        base.step(command.linear)
    assert executor.done and executor.timed_out
    assert base.t < 2.0  # the stall window, not the overall timeout, ended it


def test_overall_timeout() -> None:
    base = StalledBase(wall=10.0)
    config = PrimitiveConfig(timeout=0.3, stall_window=5.0)
    executor = PrimitiveExecutor(config)
    executor.start(Primitive.FORWARD, base.odom())
    for _ in range(5):
        executor.update(base.odom())
        base.step(0.01)  # crawling: not enough to finish in 0.3 s
    assert executor.done and executor.timed_out


def test_sonar_guard_stops_a_forward_drive() -> None:
    geometry = SonarGeometry(
        angles=[math.radians(a) for a in range(0, 360, 45)],
        beam_width=0.3,
        min_range=0.02,
        max_range=3.0,
    )
    guard = SonarGuard(geometry, GuardConfig(stop_range=0.1))
    assert guard.ahead == [0]
    near = SonarScan(
        ranges=[0.05] + [3.0] * 7, ages=[0.0] * 8, valid=[True] * 8, max_range=3.0, stamp=0.0
    )
    stale = SonarScan(
        ranges=[0.05] + [3.0] * 7, ages=[9.0] * 8, valid=[False] * 8, max_range=3.0, stamp=0.0
    )
    odom = Odometry(x=0.0, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=0.0)
    executor = PrimitiveExecutor(guard=guard)
    executor.start(Primitive.FORWARD, odom)
    assert executor.update(odom, stale).linear > 0.0  # invalid readings are ignored
    assert executor.update(odom, near).linear == 0.0
    assert executor.done and executor.timed_out
    executor.start(Primitive.BACKWARD, odom)  # backing away is never blocked by the guard
    assert executor.update(odom, near).linear < 0.0


def test_bad_primitive_and_config_are_refused() -> None:
    odom = Odometry(x=0.0, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=0.0)
    with pytest.raises(ValueError, match="primitive must be one of 0..3"):
        PrimitiveExecutor().start(7, odom)
    with pytest.raises(ValueError, match="max_linear"):
        PrimitiveConfig(max_linear=-1.0)
