"""Sensor models of the simulated robot: the ring of sonars and the colour camera.

Both read the world's truth and report what the real sensors would: the messages of
:mod:`interfaces.messages` (``SonarScan``, ``BlobList``) with noise, dropouts, missed
detections and occlusion, all drawn from the sensor's own seed. Sensor geometry is
configuration (``SonarGeometry``, :class:`CameraConfig`).

Bearings are relative to the robot's forward axis, left positive (rad); ranges in metres.
"""

from __future__ import annotations

import math
from typing import Any, Literal, NamedTuple

import msgspec
import numpy as np

from drivers.camera_model import ObjectShape, range_from_size
from interfaces.messages import N_SONARS, Blob, BlobList, SonarGeometry, SonarScan
from runtime.validation import check_positive, check_range
from sim.geometry import ray_to_room, ray_to_square, square_angular_extent, wrap_angle
from sim.noise import NormalStream
from sim.world import World, WorldConfig


def default_sonar_geometry() -> SonarGeometry:
    """The paper's ring: 16 sonars evenly spaced from straight ahead counter-clockwise,
    15 degree beams, 0.1 to 5.0 m."""
    return SonarGeometry(
        angles=[2.0 * math.pi * i / N_SONARS for i in range(N_SONARS)],
        beam_width=math.radians(15.0),
        min_range=0.1,
        max_range=5.0,
    )


class SonarConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Noise and mounting of the sonars.

    ``range_std`` (m) plus ``range_std_rel`` times the range is the Gaussian noise of a
    reading; ``dropout_prob`` the chance a sonar returns no reading (``valid`` False);
    ``rays_per_beam`` rays spread across the beam width (the nearest echo wins);
    ``mount_radius`` (m) how far from the robot centre the transducers sit (ranges are measured
    from the transducer, as the real ring reports them).
    """

    range_std: float = 0.01
    range_std_rel: float = 0.01
    dropout_prob: float = 0.02
    rays_per_beam: int = 5
    mount_radius: float = 0.18

    def __post_init__(self) -> None:
        check_range("SonarConfig.range_std", self.range_std, 0.0, 1.0)
        check_range("SonarConfig.range_std_rel", self.range_std_rel, 0.0, 1.0)
        check_range("SonarConfig.dropout_prob", self.dropout_prob, 0.0, 1.0)
        check_range("SonarConfig.rays_per_beam", self.rays_per_beam, 1, 64)
        check_range("SonarConfig.mount_radius", self.mount_radius, 0.0, 1.0)


def _check_sonar_geometry(geometry: SonarGeometry) -> None:
    """Raise ``ValueError`` for a geometry no ring could have."""
    if not geometry.angles:
        raise ValueError("SonarGeometry.angles must list at least one sonar")
    for i, angle in enumerate(geometry.angles):
        check_range(f"SonarGeometry.angles[{i}]", angle)
    check_range("SonarGeometry.beam_width", geometry.beam_width, 0.0, math.pi, low_open=True)
    check_range("SonarGeometry.min_range", geometry.min_range, 0.0)
    check_range("SonarGeometry.max_range", geometry.max_range, geometry.min_range, low_open=True)


class SonarRing:
    """A ring of sonars ray-cast against the walls and the box.

    Each sonar casts ``rays_per_beam`` rays across its beam and reports the nearest echo plus
    noise, clamped to [min_range, max_range]; nothing within range reads ``max_range``. A
    dropout reports ``max_range`` with ``valid`` False. Every reading is fresh (age 0).

    A scan's noise is drawn from ``(seed, world tick)`` alone (a counter-based generator), not
    from a stream: a runner that scans only on the ticks it needs (``sspql inprocess``) reads
    exactly what one scanning every tick (the simulated base) reads on those ticks. One
    Philox generator is kept and its state set to that counter for each scan: the same draws
    as a fresh generator, without the fresh one's cost (it seeds itself from the OS first).
    """

    def __init__(
        self,
        geometry: SonarGeometry | None = None,
        *,
        config: SonarConfig | None = None,
        seed: int | None = None,
    ) -> None:
        self.geometry = geometry or default_sonar_geometry()
        _check_sonar_geometry(self.geometry)
        self.config = config or SonarConfig()
        self._philox = np.random.Philox(0)
        self._rng = np.random.Generator(self._philox)
        self._state: Any = {}  # numpy types it as a private TypedDict
        self.reseed(seed)
        n = self.config.rays_per_beam
        width = self.geometry.beam_width
        offsets = [0.0] if n == 1 else [width * (i / (n - 1) - 0.5) for i in range(n)]
        # Rotation (cos, sin) of each ray of a beam from the beam's axis.
        self._ray_turns = [(math.cos(o), math.sin(o)) for o in offsets]

    def reseed(self, seed: int | None) -> None:
        """Draw the noise from ``seed`` from now on: the ring as built with that seed."""
        entropy = np.random.SeedSequence(seed).generate_state(2, np.uint64)
        # The key as numpy's Philox(key=[int, int]) has always made it: the list passes through
        # float64 (ints beyond int64), rounded, then into uint64; kept, so seeds read as before.
        key = np.zeros(2, dtype=np.uint64)
        key[:] = np.asarray([int(k) for k in entropy])
        # The state as plain ints: the setter reads it word by word, and indexing a list costs
        # a third of indexing an array (the same uint64 values). Scans set the counter.
        self._counter = [0, 0, 0, 0]
        self._state = {  # a fresh Philox generator's state with that key
            "bit_generator": "Philox",
            "state": {"counter": self._counter, "key": key.tolist()},
            "buffer": [0, 0, 0, 0],
            "buffer_pos": 4,
            "has_uint32": 0,
            "uinteger": 0,
        }

    def scan(self, world: World) -> SonarScan:
        """One full ring reading of ``world`` at its current time."""
        geometry, cfg = self.geometry, self.config
        robot = world.robot
        box = world.box_square
        width, height = world.config.room_width, world.config.room_height
        self._counter[1] = world.tick
        self._philox.state = self._state
        rng = self._rng
        n = len(geometry.angles)
        dropouts = rng.random(n).tolist()
        noise = rng.standard_normal(n).tolist()
        ranges: list[float] = []
        valid: list[bool] = []
        reach2 = 2.0 * box.half * box.half
        max_range, min_range = geometry.max_range, geometry.min_range
        mount_radius, dropout_prob = cfg.mount_radius, cfg.dropout_prob
        range_std, range_std_rel = cfg.range_std, cfg.range_std_rel
        rx, ry, theta = robot.x, robot.y, robot.theta
        cos, sin = math.cos, math.sin
        for mount, dropout, normal in zip(geometry.angles, dropouts, noise, strict=True):
            if dropout < dropout_prob:
                ranges.append(max_range)
                valid.append(False)
                continue
            axis = theta + mount
            ax, ay = cos(axis), sin(axis)
            ox, oy = rx + mount_radius * ax, ry + mount_radius * ay
            echo = math.inf
            vx, vy = box.x - ox, box.y - oy
            distance2 = vx * vx + vy * vy
            for turn_cos, turn_sin in self._ray_turns:
                dx, dy = ax * turn_cos - ay * turn_sin, ay * turn_cos + ax * turn_sin
                wall = ray_to_room(ox, oy, dx, dy, width, height)
                # ray_to_square's own first test, here to spare the call for rays that miss
                along = vx * dx + vy * dy
                if distance2 - along * along > reach2 or (along < 0.0 and distance2 > reach2):
                    echo = min(echo, wall)
                else:
                    echo = min(echo, wall, ray_to_square(ox, oy, dx, dy, box))
            if echo > max_range:
                reading = max_range
            else:
                noisy = echo + (range_std + range_std_rel * echo) * normal
                reading = min(max(noisy, min_range), max_range)
            ranges.append(reading)
            valid.append(True)
        return SonarScan(
            ranges=ranges,
            ages=[0.0] * len(ranges),
            valid=valid,
            max_range=geometry.max_range,
            stamp=world.time,
            tick=world.tick,
        )


class CameraConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The colour camera: mounted at the robot centre looking forward.

    ``fov`` (rad) horizontal field of view; ``max_range`` (m) farthest object centre still
    segmented; ``bearing_std`` (rad) noise of a blob's bearing; ``size_std`` relative noise
    of its apparent width; ``miss_prob`` chance an object in view is not detected in a frame.
    """

    fov: float = math.radians(60.0)
    max_range: float = 4.0
    bearing_std: float = 0.01
    size_std: float = 0.05
    miss_prob: float = 0.05

    def __post_init__(self) -> None:
        check_range("CameraConfig.fov", self.fov, 0.0, math.pi, low_open=True, high_open=True)
        check_positive("CameraConfig.max_range", self.max_range)
        check_range("CameraConfig.bearing_std", self.bearing_std, 0.0, 0.5)
        check_range("CameraConfig.size_std", self.size_std, 0.0, 0.5)
        check_range("CameraConfig.miss_prob", self.miss_prob, 0.0, 1.0)


ObjectKind = Literal["box", "goal"]

MAX_SIZE = math.pi - 1e-4
"""Widest apparent size (rad) a noisy blob reports: just under a half-turn, the widest any
object looks from outside it (the domain of the range model)."""


class ObjectView(NamedTuple):
    """An object's noise-free image in the camera: its right and left edge bearings (rad,
    camera frame, left positive, clipped to the field of view) and the distance (m) from the
    camera to its centre."""

    colour: ObjectKind
    right: float
    left: float
    distance: float


class Viewpoint:
    """What the camera sees from one position, whatever its heading: the box's distance,
    bearing and silhouette, the goal marker's distance, bearing, angular half-width and
    whether the box hides it (m, rad, world frame). A robot turning in place (every turn
    primitive and look around) sees the scene from one position for many ticks: with a
    viewpoint kept (:meth:`of`), those ticks only turn the heading.

    The parts are worked out when first needed, by the same expressions as ever: a kept
    viewpoint gives the same floats as one made afresh."""

    __slots__ = (
        "x", "y", "square", "goal", "box_distance", "box_dx", "box_dy", "_box_bearing",
        "_box_reach", "_box_bound", "_extent", "goal_distance", "goal_dx", "goal_dy",
        "goal_bearing", "goal_half", "_goal_clear",
    )

    def __init__(self, world: World) -> None:
        robot, box = world.robot, world.box_square
        self.x, self.y, self.square, self.goal = robot.x, robot.y, box, world.goal
        self.box_dx, self.box_dy = box.x - robot.x, box.y - robot.y
        self.box_distance = math.hypot(self.box_dx, self.box_dy)
        self._box_bearing: float | None = None
        self._box_reach: float | None = None
        self._box_bound = 0.0
        self._extent: tuple[float, float] | None | bool = False  # False: not worked out yet
        gx, gy = world.goal
        self.goal_distance = math.hypot(gx - robot.x, gy - robot.y)
        radius = 0.5 * world.config.goal_marker_width
        self.goal_dx = self.goal_dy = self.goal_bearing = self.goal_half = math.nan
        if radius < self.goal_distance:
            self.goal_dx = (gx - robot.x) / self.goal_distance
            self.goal_dy = (gy - robot.y) / self.goal_distance
            self.goal_bearing = math.atan2(self.goal_dy, self.goal_dx)
            self.goal_half = math.asin(radius / self.goal_distance)
        self._goal_clear: bool | None = None

    @classmethod
    def of(cls, world: World, kept: Viewpoint | None) -> Viewpoint:
        """The viewpoint of ``world`` now: ``kept`` while robot, box and goal are where it was
        made (the robot's position compares exactly: it never is 0 or NaN, which ``==``
        would confuse), else a new one."""
        robot = world.robot
        if (
            kept is not None
            and kept.square is world.box_square
            and kept.goal is world.goal
            and kept.x == robot.x
            and kept.y == robot.y
        ):
            return kept
        return cls(world)

    def box_outside(self, theta: float, half_fov: float) -> bool:
        """Whether the box surely lies wholly outside the view of a camera heading ``theta``
        (see :data:`_OUTSIDE_MARGIN`); False when unsure, e.g. close by."""
        if self._box_reach is None:
            self._box_reach = _SQRT2 * self.square.half
        if self.box_distance * 0.8 <= self._box_reach:  # the bound would exceed ~0.93 rad
            return False
        if self._box_bearing is None:
            self._box_bearing = math.atan2(self.box_dy, self.box_dx)
            self._box_bound = math.asin(self._box_reach / self.box_distance) + _OUTSIDE_MARGIN
        bearing = abs(wrap_angle(self._box_bearing - theta))
        return bearing > half_fov + self._box_bound

    def box_extent(self) -> tuple[float, float] | None:
        """:func:`square_angular_extent` of the box from here."""
        if self._extent is False:
            self._extent = square_angular_extent(self.x, self.y, self.square)
        return self._extent  # type: ignore[return-value]

    def goal_clear(self) -> bool:
        """Whether the line of sight to the goal's centre misses the box."""
        if self._goal_clear is None:
            self._goal_clear = (
                ray_to_square(self.x, self.y, self.goal_dx, self.goal_dy, self.square)
                >= self.goal_distance
            )
        return self._goal_clear


def camera_view(
    world: World, config: CameraConfig, viewpoint: Viewpoint | None = None
) -> list[ObjectView]:
    """What the camera sees of ``world``, without noise: box and goal marker when their
    centre is within range, part of them is within the field of view, and (for the goal
    marker) the line of sight to its centre is not blocked by the box.

    The box is its square's silhouette; the goal marker is a vertical cylinder of diameter
    ``goal_marker_width`` standing at the goal centre (seen through, not an obstacle).
    ``viewpoint``: the robot's current :class:`Viewpoint`, if kept by the caller.
    """
    view = viewpoint or Viewpoint(world)
    theta = world.robot.theta
    half_fov = 0.5 * config.fov
    views: list[ObjectView] = []
    box_distance = view.box_distance
    if box_distance <= config.max_range and not view.box_outside(theta, half_fov):
        extent = view.box_extent()
        if extent is not None:
            right = wrap_angle(extent[0] - theta)
            views.extend(_clip("box", right, right + extent[1] - extent[0], box_distance, config))
    goal_distance = view.goal_distance
    radius = 0.5 * world.config.goal_marker_width
    if radius < goal_distance <= config.max_range:
        centre = wrap_angle(view.goal_bearing - theta)
        half = view.goal_half
        # The clip first: the occlusion ray cast only for a marker partly in view.
        seen = _clip("goal", centre - half, centre + half, goal_distance, config)
        if seen and view.goal_clear():
            views.extend(seen)
    return views


_SQRT2 = math.sqrt(2.0)

_OUTSIDE_MARGIN = 1e-9
"""Rad added to the bound of :meth:`Viewpoint.box_outside`: far above the angles' rounding.

An object whose centre lies ``distance`` m away, every point of it within ``reach`` m of its
centre, spans at most ``asin(reach / distance)`` either side of its centre's bearing; beyond
the half-view by more than that, its clipped silhouette is empty, so skipping it changes no
view."""


def _clip(
    colour: ObjectKind, right: float, left: float, distance: float, config: CameraConfig
) -> list[ObjectView]:
    """The part of [right, left] inside the field of view, as zero or one view."""
    half_fov = 0.5 * config.fov
    right, left = max(right, -half_fov), min(left, half_fov)
    return [ObjectView(colour, right, left, distance)] if right < left else []


class Camera:
    """The colour camera with blob segmentation: ``observe`` returns one blob per object seen.

    A blob's bearing is that of the middle image column of the object's visible angular
    interval (a pinhole camera: the mean of the edges' tangents, as a blobfinder's centroid
    gives it) plus noise, its size the interval's width with noise, and its range is computed
    back from that noisy size and the object's known width and shape (so it is noisy, and
    biased when the box is seen corner-on or cut by the image edge): the distance to the
    object's centre, by :func:`drivers.camera_model.range_from_size` as the camera driver
    computes it.
    """

    def __init__(self, config: CameraConfig | None = None, *, seed: int | None = None) -> None:
        self.config = config or CameraConfig()
        self._normal = NormalStream(seed)
        self._viewpoint: Viewpoint | None = None

    def observe(self, world: World) -> BlobList:
        """The blobs of one frame of ``world`` at its current time."""
        cfg = self.config
        rng = self._normal.rng
        blobs: list[Blob] = []
        self._viewpoint = Viewpoint.of(world, self._viewpoint)
        for view in camera_view(world, cfg, self._viewpoint):
            if rng.random() < cfg.miss_prob:
                continue
            centre = math.atan(0.5 * (math.tan(view.right) + math.tan(view.left)))
            bearing = centre + cfg.bearing_std * self._normal()
            noisy = (view.left - view.right) * (1.0 + cfg.size_std * self._normal())
            size = min(max(noisy, 1e-4), MAX_SIZE)
            blobs.append(
                Blob(
                    colour=view.colour,
                    bearing=bearing,
                    size=size,
                    range=range_from_size(*object_shape(view.colour, world.config), size),
                )
            )
        return BlobList(blobs=blobs, stamp=world.time, tick=world.tick)


def object_shape(colour: ObjectKind, config: WorldConfig) -> tuple[ObjectShape, float]:
    """The camera model's shape and width (m) of an object: the box a face of side
    ``box_side`` (seen face-on), the goal marker a cylinder of diameter ``goal_marker_width``."""
    if colour == "box":
        return "face", config.box_side
    return "cylinder", config.goal_marker_width
