"""Wheel odometry corrected by the base's calibration: what the wheels do, not what they count.

A base's encoders count what the wheels were told to do, not what the robot did: a wheel of
a slightly smaller diameter, a softer tyre or a slack belt make forward moves short, turns one
way larger than the other, and a straight drive curve (Borenstein and Feng's UMBmark names
these systematic errors). Unlike slip they are the same every time, so a practitioner measures
them once and corrects the odometry for them. Over a 2 m push with the goal hidden behind the
box they are what remains of the heading error: in the simulator a base without them got the
box in on 86% of its push attempts, against 72% with them (seeds 0-7).

:class:`OdometryCalibration` holds the measured ratios (``sspql bench calibrate`` measures them
on the simulated base, as a tape measure and protractor would on the robot);
:class:`CalibratedOdometry` re-integrates each tick's odometry increment with them. The identity
calibration (every gain 1, no yaw per metre) returns the odometry unchanged, to the bit.
"""

from __future__ import annotations

import math

import msgspec

from interfaces.messages import Odometry
from runtime.validation import check_range


class OdometryCalibration(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """True motion per unit of encoder motion (ratios), and the yaw a straight drive adds.

    A forward move the encoders count as ``d`` metres truly went ``forward_gain * d``
    (``backward_gain`` for reverse); a turn counted as ``a`` radians counter-clockwise truly
    turned ``turn_gain_ccw * a`` (``turn_gain_cw`` clockwise), plus ``yaw_per_metre`` radians
    per metre truly driven (positive: the robot curves left). The default is the identity: an
    uncalibrated base.
    """

    forward_gain: float = 1.0
    backward_gain: float = 1.0
    turn_gain_ccw: float = 1.0
    turn_gain_cw: float = 1.0
    yaw_per_metre: float = 0.0

    def __post_init__(self) -> None:
        for name in ("forward_gain", "backward_gain", "turn_gain_ccw", "turn_gain_cw"):
            check_range(f"OdometryCalibration.{name}", getattr(self, name), 0.5, 1.5)
        check_range("OdometryCalibration.yaw_per_metre", self.yaw_per_metre, -1.0, 1.0)

    @property
    def identity(self) -> bool:
        """Whether this calibration changes nothing."""
        return self == IDENTITY


IDENTITY = OdometryCalibration()
"""The calibration of an uncalibrated base: every gain 1, no yaw per metre."""

SIMULATED_BASE = OdometryCalibration(
    forward_gain=0.972,
    backward_gain=1.002,
    turn_gain_ccw=1.051,
    turn_gain_cw=1.001,
    yaw_per_metre=0.050,
)
"""The simulated base's calibration as ``sspql bench calibrate`` measured it (100 runs of each
move, 2026-12-17: the means, to three places; their 95% intervals are +-0.003 to +-0.005): the
robot task's default. A real base has its own: measure it (UMBmark) and set
``[controller.perception.calibration]`` in the deployment file."""


class CalibratedOdometry:
    """Odometry re-integrated tick by tick with an :class:`OdometryCalibration`.

    Each tick's increment of the raw odometry is split into the distance driven along the
    heading (signed) and the angle turned, both corrected, and added to the calibrated pose
    with the mid-point heading, as the base integrates its encoders. The calibrated pose
    starts equal to the first raw pose after :meth:`reset`.
    """

    def __init__(self, calibration: OdometryCalibration | None = None) -> None:
        self.calibration = calibration or IDENTITY
        self._raw: Odometry | None = None
        self._pose = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """Forget the pose (a new scene: odometry restarts)."""
        self._raw = None

    def update(self, odom: Odometry) -> Odometry:
        """The calibrated pose of ``odom`` (velocities corrected alike); the next increment
        is measured from it."""
        if self.calibration.identity:
            return odom
        calibrated = self.corrected(odom)
        self._raw, self._pose = odom, (calibrated.x, calibrated.y, calibrated.theta)
        return calibrated

    def corrected(self, odom: Odometry) -> Odometry:
        """The calibrated pose of ``odom`` from the last :meth:`update` on, without taking it
        in (what a caller between two updates needs: where a primitive starts)."""
        cal = self.calibration
        if cal.identity:
            return odom
        last = self._raw
        if last is None:
            x, y, theta = odom.x, odom.y, odom.theta
        else:
            turned = math.remainder(odom.theta - last.theta, 2.0 * math.pi)
            heading = last.theta + 0.5 * turned
            driven = (odom.x - last.x) * math.cos(heading) + (odom.y - last.y) * math.sin(heading)
            driven *= cal.forward_gain if driven >= 0.0 else cal.backward_gain
            turned = turned * (cal.turn_gain_ccw if turned >= 0.0 else cal.turn_gain_cw)
            turned += cal.yaw_per_metre * driven
            x, y, theta = self._pose
            mid = theta + 0.5 * turned
            x, y = x + driven * math.cos(mid), y + driven * math.sin(mid)
            theta = math.remainder(theta + turned, 2.0 * math.pi)
        linear = odom.linear * (cal.forward_gain if odom.linear >= 0.0 else cal.backward_gain)
        angular = odom.angular * (cal.turn_gain_ccw if odom.angular >= 0.0 else cal.turn_gain_cw)
        return msgspec.structs.replace(
            odom, x=x, y=y, theta=theta, linear=linear, angular=angular + cal.yaw_per_metre * linear
        )
