"""Synthetic camera frames agree with the camera model (sim.render)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.render import FrameRenderer, RenderConfig
from sim.sensors import Camera, CameraConfig
from sim.world import Pose, World

EXACT_CAMERA = CameraConfig(bearing_std=0.0, size_std=0.0, miss_prob=0.0)


BOX = Pose(2.0, 2.0, 0.0)


def world_at(robot: Pose, box: Pose = BOX) -> World:
    world = World(seed=0)
    world.reset(robot=robot, box=box)
    return world


def columns_of(frame: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    return np.flatnonzero(np.all(frame == colour, axis=2).any(axis=0))


def test_frame_shape_and_type() -> None:
    frame = FrameRenderer().render(world_at(Pose(1.0, 2.0, 0.0)))
    assert frame.shape == (480, 640, 3)
    assert frame.dtype == np.uint8


def test_column_and_bearing_are_inverse() -> None:
    renderer = FrameRenderer()
    assert renderer.column(0.0) == 320.0
    assert renderer.column(math.radians(30.0)) == pytest.approx(0.0)
    assert renderer.bearing(renderer.column(0.2)) == pytest.approx(0.2)


@pytest.mark.parametrize("heading", [0.0, -0.25, 0.3])
def test_rendered_box_centre_matches_the_blob_bearing(heading: float) -> None:
    world = world_at(Pose(1.0, 2.0, heading))
    renderer = FrameRenderer(EXACT_CAMERA)
    (blob,) = Camera(EXACT_CAMERA).observe(world).blobs
    columns = columns_of(renderer.render(world), RenderConfig().box_colour)
    centre = 0.5 * (columns[0] + columns[-1] + 1)
    pixel = renderer.bearing(320.0) - renderer.bearing(321.0)
    assert renderer.bearing(centre) == pytest.approx(blob.bearing, abs=pixel)
    width = renderer.bearing(columns[0]) - renderer.bearing(columns[-1] + 1)
    assert width == pytest.approx(blob.size, rel=0.05)


def test_goal_marker_is_drawn_and_hidden_behind_the_box() -> None:
    goal_colour = RenderConfig().goal_colour
    renderer = FrameRenderer(EXACT_CAMERA)
    visible = renderer.render(world_at(Pose(1.0, 2.0, 0.0), Pose(2.0, 3.0, 0.0)))
    assert columns_of(visible, goal_colour).size > 0
    hidden = renderer.render(world_at(Pose(1.0, 2.0, 0.0)))
    assert columns_of(hidden, goal_colour).size == 0


def test_nothing_coloured_when_facing_away() -> None:
    frame = FrameRenderer().render(world_at(Pose(1.0, 2.0, math.pi)))
    cfg = RenderConfig()
    assert columns_of(frame, cfg.box_colour).size == 0
    assert columns_of(frame, cfg.goal_colour).size == 0


def test_pixel_noise_is_seeded() -> None:
    world = world_at(Pose(1.0, 2.0, 0.0))
    noisy = RenderConfig(pixel_noise=5.0)
    first = FrameRenderer(config=noisy, seed=1).render(world)
    assert np.array_equal(first, FrameRenderer(config=noisy, seed=1).render(world))
    assert not np.array_equal(first, FrameRenderer(config=noisy, seed=2).render(world))
