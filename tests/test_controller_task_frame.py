"""The task frame (SPEC eq. 6): box at the origin, goal on +x."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.task.frame import TaskFrame, wrap_angle


def test_box_maps_to_origin_and_goal_to_positive_x() -> None:
    frame = TaskFrame.from_points((2.0, 2.0), (2.0, 4.0))  # goal straight up (+y)
    assert frame.point(2.0, 2.0) == pytest.approx((0.0, 0.0))
    assert frame.point(2.0, 4.0) == pytest.approx((2.0, 0.0))
    assert frame.dtheta == pytest.approx(-math.pi / 2)


def test_point_behind_the_box_maps_to_negative_x() -> None:
    frame = TaskFrame.from_points((2.0, 2.0), (2.0, 4.0))
    assert frame.point(2.0, 1.5) == pytest.approx((-0.5, 0.0))
    # left of the box-to-goal direction is +y in the task frame
    assert frame.point(1.0, 2.0) == pytest.approx((0.0, 1.0))


def test_heading_towards_the_goal_is_zero() -> None:
    frame = TaskFrame.from_points((1.0, 1.0), (2.0, 2.0))
    assert frame.heading(math.pi / 4) == pytest.approx(0.0)
    assert frame.heading(3 * math.pi / 4) == pytest.approx(math.pi / 2)


def test_identity_when_goal_is_on_world_x() -> None:
    frame = TaskFrame.from_points((2.0, 2.0), (4.0, 2.0))
    assert frame.pose(1.5, 2.5, 0.3) == pytest.approx((-0.5, 0.5, 0.3))


def test_coincident_or_non_finite_points_are_refused() -> None:
    with pytest.raises(ValueError, match="coincide"):
        TaskFrame.from_points((1.0, 1.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="finite"):
        TaskFrame.from_points((math.nan, 1.0), (2.0, 1.0))


coordinate = st.floats(-10.0, 10.0, allow_nan=False)


@given(coordinate, coordinate, coordinate, coordinate, coordinate, st.floats(-7.0, 7.0))
def test_inverse_undoes_the_transform(
    bx: float, by: float, px: float, py: float, angle: float, theta: float
) -> None:
    goal = (bx + math.cos(angle), by + math.sin(angle))
    frame = TaskFrame.from_points((bx, by), goal)
    assert frame.inverse_point(*frame.point(px, py)) == pytest.approx((px, py), abs=1e-9)
    back = frame.inverse_heading(frame.heading(theta))
    assert abs(wrap_angle(back - theta)) < 1e-9
    assert math.hypot(*frame.point(px, py)) == pytest.approx(math.hypot(px - bx, py - by))
