"""Validation of the world's and the sensors' configuration and of reset poses."""

from __future__ import annotations

import math

import msgspec
import pytest

from interfaces.messages import SonarGeometry
from sim.sensors import CameraConfig, SonarConfig, SonarRing, default_sonar_geometry
from sim.world import (
    ActuatorBias,
    BoxFriction,
    FloorPatch,
    Pose,
    WheelSlip,
    World,
    WorldConfig,
)

BOX = Pose(2.0, 2.0, 0.0)


def test_defaults_are_the_shared_scenario() -> None:
    cfg = WorldConfig()
    assert (cfg.room_width, cfg.room_height, cfg.box_side) == (5.0, 4.0, 0.3)
    assert (cfg.goal, cfg.goal_radius, cfg.robot_radius, cfg.dt) == ((4.0, 2.0), 0.3, 0.18, 0.1)
    assert cfg.floor_patches


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: WorldConfig(room_width=-1.0), "WorldConfig.room_width"),
        (lambda: WorldConfig(dt=0.0), "WorldConfig.dt"),
        (lambda: WorldConfig(robot_radius=math.nan), "WorldConfig.robot_radius"),
        (lambda: WorldConfig(goal=(6.0, 2.0)), r"WorldConfig.goal\[0\]"),
        (lambda: WorldConfig(room_width=0.3), "must fit"),
        (lambda: WorldConfig(floor_patches=(FloorPatch(4.5, 0.0, 5.5, 1.0),)), "floor_patches"),
        (lambda: FloorPatch(1.0, 1.0, 0.5, 2.0), "x_min < x_max"),
        (lambda: ActuatorBias(turn_gain_ccw=3.0), "ActuatorBias.turn_gain_ccw"),
        (lambda: WheelSlip(correlation=1.0), "WheelSlip.correlation"),
        (lambda: BoxFriction(along_std=-0.1), "BoxFriction.along_std"),
        (lambda: SonarConfig(dropout_prob=1.5), "SonarConfig.dropout_prob"),
        (lambda: CameraConfig(fov=4.0), "CameraConfig.fov"),
    ],
)
def test_bad_config_values_name_the_field(make: object, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make()  # type: ignore[operator]


def test_decoding_validates_and_refuses_unknown_fields() -> None:
    toml = b"room_width = 6.0\n[slip]\nlinear_std = 0.1\n"
    cfg = msgspec.toml.decode(toml, type=WorldConfig)
    assert (cfg.room_width, cfg.slip.linear_std) == (6.0, 0.1)
    with pytest.raises(msgspec.ValidationError, match="WheelSlip.linear_std"):
        msgspec.toml.decode(b"[slip]\nlinear_std = 2.0\n", type=WorldConfig)
    with pytest.raises(msgspec.ValidationError, match="unknown field `bogus`"):
        msgspec.toml.decode(b"bogus = 1\n", type=WorldConfig)


def test_world_refuses_a_non_config() -> None:
    with pytest.raises(TypeError, match="WorldConfig"):
        World({"dt": 0.1})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "robot, box, message",
    [
        (Pose(0.1, 2.0, 0.0), BOX, "robot .* not inside the room"),
        (Pose(1.0, 1.0, 0.0), Pose(4.95, 2.0, 0.0), "box .* not inside the room"),
        (Pose(1.8, 2.0, 0.0), BOX, "overlaps box"),
        (Pose(1.0, math.inf, 0.0), BOX, "robot.y"),
    ],
)
def test_reset_refuses_impossible_poses(robot: Pose, box: Pose, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        World(seed=0).reset(robot=robot, box=box)


def test_reset_refuses_a_goal_outside_the_room() -> None:
    with pytest.raises(ValueError, match=r"goal\[1\]"):
        World(seed=0).reset(robot=Pose(1.0, 1.0, 0.0), box=BOX, goal=(2.0, 9.0))


def test_using_the_world_before_reset_is_an_error() -> None:
    world = World(seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        world.step(0.1, 0.0)
    with pytest.raises(RuntimeError, match="reset"):
        world.odometry()


def test_step_refuses_non_finite_speeds() -> None:
    world = World(seed=0)
    world.reset(robot=Pose(1.0, 1.0, 0.0), box=BOX)
    with pytest.raises(ValueError, match="linear=nan"):
        world.step(math.nan, 0.0)


def test_sonar_geometry_is_checked() -> None:
    bad = msgspec.structs.replace(default_sonar_geometry(), min_range=6.0)
    with pytest.raises(ValueError, match="SonarGeometry.max_range"):
        SonarRing(bad)
    with pytest.raises(ValueError, match="at least one sonar"):
        SonarRing(SonarGeometry(angles=[], beam_width=0.2, min_range=0.1, max_range=5.0))


def test_default_sonar_geometry_is_the_ring_of_16() -> None:
    geometry = default_sonar_geometry()
    assert len(geometry.angles) == 16
    assert geometry.angles[4] == pytest.approx(math.pi / 2)
    assert (geometry.min_range, geometry.max_range) == (0.1, 5.0)
    assert math.degrees(geometry.beam_width) == pytest.approx(15.0)

