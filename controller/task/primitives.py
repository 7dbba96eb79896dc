"""The four motion primitives (SPEC "Actions"), each a closed loop on odometry run to completion.

A primitive is one learning step: forward 0.3 m, backward 0.2 m, turn +30 deg, turn -25 deg.
The executor drives it with proportional control under speed limits (holding the start heading
while driving straight) until the odometry says the target is reached, and gives up when the
robot makes no odometry progress for a while (blocked by a wall or the box) or runs out of time.

Wheel odometry can keep counting while the wheels slip against an obstacle (the simulated base
does), so drives are also guarded by the sonars in the direction of travel
(:class:`SonarGuard`): something closer than ``stop_range`` ends the drive as timed out.
"""

from __future__ import annotations

import math
from enum import IntEnum

import msgspec

from controller.task.frame import wrap_angle
from interfaces.messages import CmdVel, Odometry, SonarGeometry, SonarScan
from runtime.validation import check_fields_positive


class Primitive(IntEnum):
    """The action ids of the learners (Discrete(4))."""

    FORWARD = 0
    BACKWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3

    @property
    def is_translation(self) -> bool:
        """Whether the primitive drives (rather than turns in place)."""
        return self in (Primitive.FORWARD, Primitive.BACKWARD)


class PrimitiveConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Targets, gains, limits and give-up rules of the primitives (SI units)."""

    forward_distance: float = 0.3
    backward_distance: float = 0.2
    turn_left_angle: float = math.radians(30.0)
    turn_right_angle: float = math.radians(25.0)
    """Magnitude (rad) of the clockwise turn."""
    max_linear: float = 0.3
    """Speed limit (m/s)."""
    max_angular: float = 1.2
    """Yaw-rate limit (rad/s)."""
    min_linear: float = 0.04
    """Least speed (m/s) commanded while outside tolerance, so the P-law does not crawl."""
    min_angular: float = 0.15
    """Least yaw rate (rad/s) commanded while outside tolerance."""
    linear_gain: float = 2.0
    """Forward speed per metre of remaining distance (1/s)."""
    angular_gain: float = 3.0
    """Yaw rate per radian of remaining angle (1/s)."""
    heading_gain: float = 2.0
    """Yaw rate per radian of heading error while driving straight (1/s)."""
    distance_tolerance: float = 0.01
    angle_tolerance: float = math.radians(2.0)
    stall_window: float = 1.0
    """Seconds without new odometry progress that count as blocked."""
    stall_distance: float = 0.01
    """Progress (m) of a drive that proves the robot is not blocked."""
    stall_angle: float = math.radians(1.0)
    """Progress (rad) of a turn that proves the robot is not blocked."""
    timeout: float = 6.0
    """Seconds after which a primitive gives up whatever happens."""

    def __post_init__(self) -> None:
        check_fields_positive(self)
        if self.min_linear > self.max_linear or self.min_angular > self.max_angular:
            raise ValueError("PrimitiveConfig min speeds must not exceed the max speeds")

    def target(self, primitive: Primitive) -> float:
        """The signed target of a primitive: metres along the heading or radians CCW."""
        return {
            Primitive.FORWARD: self.forward_distance,
            Primitive.BACKWARD: -self.backward_distance,
            Primitive.TURN_LEFT: self.turn_left_angle,
            Primitive.TURN_RIGHT: -self.turn_right_angle,
        }[primitive]


class GuardConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The sonar safety stop of drives: what is too close in the direction of travel."""

    stop_range: float = 0.12
    """A valid sonar reading below this (m) inside the watched cone stops the drive."""
    half_angle: float = math.radians(25.0)
    """Half-width (rad) of the cone, ahead for forward drives and behind for backward ones."""

    def __post_init__(self) -> None:
        check_fields_positive(self)


class SonarGuard:
    """Says when something is too close ahead of (or behind) a drive, from the sonars looking
    that way."""

    def __init__(self, geometry: SonarGeometry, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.geometry = geometry
        """The ring the guard reads (the stall check of the odometry reads it too)."""
        half = self.config.half_angle
        self.ahead = [i for i, a in enumerate(geometry.angles) if abs(wrap_angle(a)) <= half]
        self.behind = [
            i for i, a in enumerate(geometry.angles) if abs(wrap_angle(a + math.pi)) <= half
        ]

    def blocked(self, scan: SonarScan, *, forward: bool = True) -> bool:
        """Whether a valid reading in the cone ahead (``forward``) or behind is too close."""
        limit = self.config.stop_range
        watched = self.ahead if forward else self.behind
        return any(scan.valid[i] and scan.ranges[i] < limit for i in watched)


def _drive(error: float, gain: float, floor: float, limit: float) -> float:
    """A P-law command: ``gain * error`` clamped to [floor, limit] in magnitude, sign of error."""
    return math.copysign(min(max(abs(gain * error), floor), limit), error)


class PrimitiveExecutor:
    """Runs one primitive at a time on odometry: ``start``, then ``update`` every tick.

    ``done`` turns True when the target is reached, the robot is blocked (no progress for
    ``stall_window`` s), the ``timeout`` passes, the sonar ``guard`` sees an obstacle in the
    direction of a drive or :meth:`stop` is called; ``timed_out`` tells the failures apart from
    success. A finished executor commands zero velocity.
    """

    def __init__(
        self, config: PrimitiveConfig | None = None, *, guard: SonarGuard | None = None
    ) -> None:
        self.config = config or PrimitiveConfig()
        self.guard = guard
        self.primitive: Primitive | None = None
        self.done = True
        self.timed_out = False
        self._start = (0.0, 0.0, 0.0)
        self._target = 0.0
        self._t0 = 0.0
        self._best_progress = 0.0
        self._t_progress = 0.0

    def start(
        self, primitive: Primitive | int, odom: Odometry, *, target: float | None = None
    ) -> None:
        """Begin ``primitive`` from the pose in ``odom`` (its stamp starts the clocks).

        ``target`` overrides the configured signed target (m along the heading for drives,
        rad CCW for turns), for set-up motions such as turning to a given heading.
        """
        try:
            self.primitive = Primitive(primitive)
        except ValueError:
            raise ValueError(f"primitive must be one of 0..3, got {primitive!r}") from None
        if target is not None and not math.isfinite(target):
            raise ValueError(f"target must be finite, got {target}")
        self._start = (odom.x, odom.y, odom.theta)
        self._target = self.config.target(self.primitive) if target is None else target
        self._t0 = self._t_progress = odom.stamp
        self._best_progress = 0.0
        self.done = False
        self.timed_out = False

    def stop(self) -> None:
        """Abandon the running primitive (a safety stop): it ends as timed out."""
        if not self.done:
            self.done = True
            self.timed_out = True

    def progress(self, odom: Odometry) -> float:
        """Signed progress of the running primitive: metres along the start heading or radians."""
        x0, y0, theta0 = self._start
        if self.primitive is not None and self.primitive.is_translation:
            return (odom.x - x0) * math.cos(theta0) + (odom.y - y0) * math.sin(theta0)
        return wrap_angle(odom.theta - theta0)

    @property
    def needs_sonar(self) -> bool:
        """Whether :meth:`update` uses a sonar scan this tick (a guarded drive)."""
        return (
            self.guard is not None
            and not self.done
            and self.primitive is not None
            and self.primitive.is_translation
        )

    def update(self, odom: Odometry, sonar: SonarScan | None = None) -> CmdVel:
        """The command for this tick (zero once ``done``); ``sonar`` feeds the guard."""
        if self.done or self.primitive is None:
            return self._command(0.0, 0.0, odom)
        if sonar is not None and self._guard_stops(sonar):
            self.stop()
            return self._command(0.0, 0.0, odom)
        cfg = self.config
        progress = self.progress(odom)
        error = self._target - progress
        translation = self.primitive.is_translation
        tolerance = cfg.distance_tolerance if translation else cfg.angle_tolerance
        if abs(error) <= tolerance:
            self.done = True
            return self._command(0.0, 0.0, odom)
        if self._blocked(progress, odom.stamp):
            self.done = self.timed_out = True
            return self._command(0.0, 0.0, odom)
        if translation:
            linear = _drive(error, cfg.linear_gain, cfg.min_linear, cfg.max_linear)
            heading_error = wrap_angle(self._start[2] - odom.theta)
            angular = max(-cfg.max_angular, min(cfg.max_angular, cfg.heading_gain * heading_error))
            return self._command(linear, angular, odom)
        angular = _drive(error, cfg.angular_gain, cfg.min_angular, cfg.max_angular)
        return self._command(0.0, angular, odom)

    def _guard_stops(self, sonar: SonarScan) -> bool:
        """Whether the guard sees an obstacle in the direction of the running drive."""
        if self.guard is None or self.primitive is None or not self.primitive.is_translation:
            return False
        return self.guard.blocked(sonar, forward=self.primitive is Primitive.FORWARD)

    def _blocked(self, progress: float, now: float) -> bool:
        """Whether the timeout passed or the progress towards the target stalled."""
        cfg = self.config
        if now - self._t0 >= cfg.timeout:
            return True
        toward = progress if self._target > 0.0 else -progress
        translation = self.primitive is not None and self.primitive.is_translation
        threshold = cfg.stall_distance if translation else cfg.stall_angle
        if toward >= self._best_progress + threshold:
            self._best_progress = toward
            self._t_progress = now
        return now - self._t_progress >= cfg.stall_window

    @staticmethod
    def _command(linear: float, angular: float, odom: Odometry) -> CmdVel:
        return CmdVel(linear=linear, angular=angular, tick=odom.tick, stamp=odom.stamp)
