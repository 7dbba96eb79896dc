"""The camera model shared by the simulated camera and the camera driver (drivers.camera_model)."""

from __future__ import annotations

import math

import pytest

from drivers.camera_config import BOX_TARGET, GOAL_TARGET, Intrinsics
from drivers.camera_model import (
    bearing_column,
    column_bearing,
    field_of_view,
    focal_length,
    range_from_size,
)
from sim.render import FrameRenderer
from sim.sensors import object_shape
from sim.world import WorldConfig


def test_range_from_size_of_a_face_and_a_cylinder() -> None:
    # A 0.3 m face 0.85 m away spans 2 atan(0.15 / 0.85); the box centre is 0.15 m behind it.
    assert range_from_size("face", 0.3, 2.0 * math.atan(0.15 / 0.85)) == pytest.approx(1.0)
    # A 0.4 m cylinder whose centre is 3 m away spans 2 asin(0.2 / 3).
    assert range_from_size("cylinder", 0.4, 2.0 * math.asin(0.2 / 3.0)) == pytest.approx(3.0)
    # Wider looks nearer.
    assert range_from_size("face", 0.3, 0.4) < range_from_size("face", 0.3, 0.2)


@pytest.mark.parametrize(
    ("shape", "width", "size", "message"),
    [
        ("face", 0.0, 0.3, "width"),
        ("face", 0.3, 0.0, "size"),
        ("cylinder", 0.3, math.pi, "size"),
        ("sphere", 0.3, 0.3, "shape"),
    ],
)
def test_range_from_size_refuses_bad_input(
    shape: str, width: float, size: float, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        range_from_size(shape, width, size)  # type: ignore[arg-type]


def test_columns_and_bearings_are_inverse_and_left_positive() -> None:
    focal = focal_length(640, math.radians(60.0))
    assert focal == pytest.approx(554.256, abs=1e-3)
    assert field_of_view(640, focal) == pytest.approx(math.radians(60.0))
    assert column_bearing(0.0, centre=320.0, focal=focal) == pytest.approx(math.radians(30.0))
    assert bearing_column(0.2, centre=320.0, focal=focal) < 320.0  # left of centre
    for bearing in (-0.5, 0.0, 0.3):
        column = bearing_column(bearing, centre=320.0, focal=focal)
        assert column_bearing(column, centre=320.0, focal=focal) == pytest.approx(bearing)
    with pytest.raises(ValueError, match="field of view"):
        focal_length(640, math.pi)
    with pytest.raises(ValueError, match="positive"):
        field_of_view(640, 0.0)


def test_simulator_and_driver_use_the_same_model() -> None:
    """The renderer's columns and the driver's intrinsics agree (pixel centres at c + 0.5 in
    the one, at c in the other), and so do the simulated and driver objects' ranges."""
    renderer, intrinsics = FrameRenderer(), Intrinsics()
    for column in (0, 100, 319, 500, 639):
        assert renderer.bearing(column + 0.5) == pytest.approx(
            intrinsics.bearing(column), abs=1e-5
        )
    world = WorldConfig()
    for colour, target in (("box", BOX_TARGET), ("goal", GOAL_TARGET)):
        shape, width = object_shape(colour, world)  # type: ignore[arg-type]
        assert (shape, width) == (target.shape, target.width)
        assert target.range_from_size(0.25) == range_from_size(shape, width, 0.25)
