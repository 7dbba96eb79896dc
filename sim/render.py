"""Synthetic camera frames of the world, for the camera driver's emulator.

A pinhole camera (:mod:`drivers.camera_model`, the model the camera driver segments with)
at the robot centre, ``camera_height`` above the floor, looking level along the robot's
heading with the field of view of :class:`~sim.sensors.CameraConfig`. Walls and
floor are flat grey tones; the box and the goal marker are saturated colour rectangles whose
columns come from :func:`sim.sensors.camera_view` (the same geometry, clipping and occlusion
as :meth:`Camera.observe`, without its noise), so segmenting a frame recovers the blobs the
camera model reports. Rows follow each object's height and distance. Frames are BGR
``uint8`` arrays of shape (height, width, 3), as OpenCV returns them.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from drivers.camera_model import bearing_column, column_bearing, focal_length
from runtime.validation import check_positive, check_range
from sim.geometry import ray_to_room
from sim.noise import NormalStream
from sim.sensors import CameraConfig, ObjectView, camera_view
from sim.world import World

BGR = tuple[int, int, int]


class RenderConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Image size (px), heights (m) and colours (BGR) of a rendered frame.

    The defaults colour the box red (OpenCV hue 0) and the goal marker green (hue 60), both
    fully saturated, on unsaturated walls and floor. ``pixel_noise`` is the standard deviation
    of Gaussian noise added to every channel (0: exact frames).
    """

    width: int = 640
    height: int = 480
    camera_height: float = 0.25
    box_height: float = 0.3
    marker_height: float = 0.6
    wall_height: float = 1.0
    box_colour: BGR = (0, 0, 220)
    goal_colour: BGR = (0, 200, 0)
    wall_colour: BGR = (180, 190, 195)
    floor_colour: BGR = (90, 95, 100)
    ceiling_colour: BGR = (235, 235, 235)
    pixel_noise: float = 0.0

    def __post_init__(self) -> None:
        check_range("RenderConfig.width", self.width, 16, 8192)
        check_range("RenderConfig.height", self.height, 16, 8192)
        for name in ("camera_height", "box_height", "marker_height", "wall_height"):
            check_positive(f"RenderConfig.{name}", getattr(self, name))
        for name in ("box_colour", "goal_colour", "wall_colour", "floor_colour", "ceiling_colour"):
            for channel in getattr(self, name):
                check_range(f"RenderConfig.{name}", channel, 0, 255)
        check_range("RenderConfig.pixel_noise", self.pixel_noise, 0.0, 128.0)


class FrameRenderer:
    """Renders what the robot's camera sees of a world as a BGR image."""

    def __init__(
        self,
        camera: CameraConfig | None = None,
        config: RenderConfig | None = None,
        *,
        seed: int | None = None,
    ) -> None:
        self.camera = camera or CameraConfig()
        self.config = config or RenderConfig()
        # Focal length (px) that spans the field of view across the image width.
        self.focal = focal_length(self.config.width, self.camera.fov)
        self._centre_column = 0.5 * self.config.width
        self._centre_row = 0.5 * self.config.height
        self._column_bearings = [self.bearing(c + 0.5) for c in range(self.config.width)]
        self._normal = NormalStream(seed)

    def column(self, bearing: float) -> float:
        """Image column (px, from the left edge) where a bearing (rad, left positive) falls."""
        return bearing_column(bearing, centre=self._centre_column, focal=self.focal)

    def bearing(self, column: float) -> float:
        """Bearing (rad, left positive) of an image column (px from the left edge)."""
        return column_bearing(column, centre=self._centre_column, focal=self.focal)

    def _row(self, height: float, depth: float) -> float:
        """Image row (px, from the top) of a point ``height`` m above the floor ``depth`` m
        ahead along the optical axis."""
        return self._centre_row - self.focal * (height - self.config.camera_height) / depth

    def render(self, world: World) -> np.ndarray:
        """The frame the camera sees of ``world`` now."""
        cfg = self.config
        frame = np.empty((cfg.height, cfg.width, 3), dtype=np.uint8)
        self._draw_room(frame, world)
        views = sorted(camera_view(world, self.camera), key=lambda v: -v.distance)
        for view in views:  # far to near: nearer objects paint over farther ones
            self._draw_object(frame, view)
        if cfg.pixel_noise > 0.0:
            noise = self._normal.rng.normal(0.0, cfg.pixel_noise, frame.shape)
            frame = np.clip(frame + noise, 0, 255).astype(np.uint8)
        return frame

    def _draw_room(self, frame: np.ndarray, world: World) -> None:
        """Ceiling, walls and floor, column by column from the distance to the wall."""
        cfg = self.config
        robot = world.robot
        width, height = world.config.room_width, world.config.room_height
        frame[:] = cfg.wall_colour
        for column, bearing in enumerate(self._column_bearings):
            heading = robot.theta + bearing
            distance = ray_to_room(
                robot.x, robot.y, math.cos(heading), math.sin(heading), width, height
            )
            depth = max(distance * math.cos(bearing), 1e-3)
            top = self._clip_row(self._row(cfg.wall_height, depth))
            bottom = self._clip_row(self._row(0.0, depth))
            frame[:top, column] = cfg.ceiling_colour
            frame[bottom:, column] = cfg.floor_colour

    def _draw_object(self, frame: np.ndarray, view: ObjectView) -> None:
        """A vertical rectangle between the view's edge bearings, standing on the floor."""
        cfg = self.config
        is_box = view.colour == "box"
        depth = max(view.distance * math.cos(0.5 * (view.left + view.right)), 1e-3)
        top = self._clip_row(self._row(cfg.box_height if is_box else cfg.marker_height, depth))
        bottom = self._clip_row(self._row(0.0, depth))
        first = max(0, round(self.column(view.left)))
        last = min(cfg.width, round(self.column(view.right)))
        frame[top:bottom, first:last] = cfg.box_colour if is_box else cfg.goal_colour

    def _clip_row(self, row: float) -> int:
        return min(max(round(row), 0), self.config.height)
