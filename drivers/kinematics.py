"""Differential-drive kinematics between body velocity and motor turns, both ways.

A motor turning ``m`` turns turns its wheel ``m / gear_ratio`` turns; ``direction`` (+1 or -1)
says which sign of motor velocity drives that wheel forward (the right motor of a symmetric
base is usually mounted mirrored, so -1). Wheel radius and track (distance between the wheel
contact points) are metres. Shared by the base driver and the ODrive emulator so the two
always agree.
"""

from __future__ import annotations

import math

import msgspec


class DiffDriveConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Geometry of the base: metres, dimensionless ratio and signs."""

    wheel_radius: float = 0.05
    track: float = 0.30
    gear_ratio: float = 1.0
    left_direction: int = 1
    right_direction: int = -1

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "track", "gear_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"DiffDriveConfig.{name} must be positive, got {value}")
        for name in ("left_direction", "right_direction"):
            if getattr(self, name) not in (1, -1):
                raise ValueError(f"DiffDriveConfig.{name} must be 1 or -1")


class DiffDrive:
    """Converts (linear m/s, angular rad/s) <-> (left, right) motor turns/s and turns."""

    def __init__(self, config: DiffDriveConfig) -> None:
        self.config = config
        # metres travelled by the wheel per motor turn
        self._metres_per_turn = 2.0 * math.pi * config.wheel_radius / config.gear_ratio

    def motor_velocities(self, linear: float, angular: float) -> tuple[float, float]:
        """Motor velocities (turns/s) of (left, right) for a body velocity."""
        half = 0.5 * self.config.track * angular
        return (
            self.config.left_direction * (linear - half) / self._metres_per_turn,
            self.config.right_direction * (linear + half) / self._metres_per_turn,
        )

    def wheel_distances(self, left_turns: float, right_turns: float) -> tuple[float, float]:
        """Ground distance (m) each wheel rolled forward for motor turns (left, right)."""
        return (
            self.config.left_direction * left_turns * self._metres_per_turn,
            self.config.right_direction * right_turns * self._metres_per_turn,
        )

    def body_velocity(self, left: float, right: float) -> tuple[float, float]:
        """(linear m/s, angular rad/s) of motor velocities (left, right) in turns/s."""
        v_left, v_right = self.wheel_distances(left, right)
        return 0.5 * (v_left + v_right), (v_right - v_left) / self.config.track


class OdometryIntegrator:
    """Dead reckoning from motor positions (turns): pose in the odometry frame (m, m, rad).

    The first update only records the starting positions. Each later one integrates the arc
    driven since the previous update (exact for constant wheel speeds between updates).
    """

    def __init__(self, drive: DiffDrive) -> None:
        self.drive = drive
        self.x = 0.0
        self.y = 0.0
        self.theta = 0.0
        self._last: tuple[float, float] | None = None

    def update(self, left_turns: float, right_turns: float) -> None:
        """Advance the pose to the motor positions now reported."""
        if self._last is not None:
            d_left, d_right = self.drive.wheel_distances(
                left_turns - self._last[0], right_turns - self._last[1]
            )
            distance = 0.5 * (d_left + d_right)
            rotation = (d_right - d_left) / self.drive.config.track
            if abs(rotation) < 1e-9:
                chord = distance
            else:
                chord = 2.0 * distance / rotation * math.sin(0.5 * rotation)
            heading = self.theta + 0.5 * rotation
            self.x += chord * math.cos(heading)
            self.y += chord * math.sin(heading)
            self.theta = math.remainder(self.theta + rotation, math.tau)
        self._last = (left_turns, right_turns)
