"""Odometry that the sonars may contradict: a robot pinned against a wall has not moved.

Wheel odometry integrates what the wheels turn. Pinned against a wall, or pushing a box that a
wall holds, the wheels slip and odometry keeps counting (in the simulator, as on a real floor,
a robot can "drive" metres while standing still), and everything placed by it drifts along:
the box and goal estimates, the task state, the primitives' progress. The sonar ring sees the
truth of it: driving along the robot's axis, the sonars looking fore and aft see their ranges
change by the distance driven (times the cosine of their angle to the axis); pinned, nothing
changes.

:class:`TrustedOdometry` compares, over a sliding window, the odometry's displacement along the
heading with the range changes of those sonars. When odometry says the robot drove at least
``min_motion`` but no sonar that could have seen it did (each a valid, in-range, non-contact
reading at both ends of the window, with an expected change of at least ``min_expected``), the
robot is stalled: the odometry motion of the window, and of every tick while it stays stalled,
is taken back (a translation offset, heading kept). The corrected pose is what the controller's
perception and task use; a stalled robot's estimates stay where they were.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import msgspec

from interfaces.messages import Odometry, SonarGeometry, SonarScan
from runtime.validation import check_fields_positive


class StallConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """When the sonars overrule the odometry (SI units)."""

    window: float = 1.0
    """Seconds of history compared (odometry displacement against sonar range changes)."""
    min_motion: float = 0.06
    """Odometry displacement (m) along the heading over the window that sonars must confirm."""
    min_expected: float = 0.05
    """Least expected range change (m) of a sonar for it to count as able to see the motion."""
    evidence: float = 0.4
    """Fraction of its expected range change a sonar must show to confirm the motion."""
    axis_cosine: float = 0.7
    """Sonars whose angle to the robot's axis has a cosine at least this (within ~45 degrees
    fore or aft) are compared; side sonars see little of a drive along the axis."""
    contact_range: float = 0.05
    """Readings within this (m) of the sonar's minimum are contact (the pushed box moves with
    the robot) and prove nothing."""
    max_turn: float = math.radians(10.0)
    """A window in which the heading changed more than this (rad) is not judged: turning moves
    every range."""

    def __post_init__(self) -> None:
        check_fields_positive(self)


@dataclass(frozen=True, slots=True)
class _Sample:
    stamp: float
    x: float
    y: float
    theta: float
    ranges: list[float]
    valid: list[bool]


class TrustedOdometry:
    """Odometry corrected for stalls that the sonars show (see the module docstring)."""

    def __init__(self, config: StallConfig | None = None) -> None:
        self.config = config or StallConfig()
        self.stalled = False
        """Whether the robot is stalled now (odometry moving, the world not)."""
        self.stalls = 0
        """Stalls detected since :meth:`reset`."""
        self._history: deque[_Sample] = deque()
        self._offset = (0.0, 0.0)
        self._last: Odometry | None = None
        self._axial: tuple[SonarGeometry | None, list[tuple[int, float]]] = (None, [])

    def reset(self) -> None:
        """Forget the history and the correction (a new scene: odometry restarts)."""
        self.stalled = False
        self.stalls = 0
        self._history.clear()
        self._offset = (0.0, 0.0)
        self._last = None

    def update(
        self, odom: Odometry, sonar: SonarScan | None, geometry: SonarGeometry | None
    ) -> Odometry:
        """The corrected pose of ``odom``; ``sonar`` (read by a ring of ``geometry``) judges
        the stall when given."""
        last, self._last = self._last, odom
        if self.stalled and last is not None:
            self._shift(odom.x - last.x, odom.y - last.y)
        if sonar is not None and geometry is not None and len(geometry.angles) == len(
            sonar.ranges
        ):
            self._judge(odom, sonar, geometry)
        return self.corrected(odom)

    def corrected(self, odom: Odometry) -> Odometry:
        """``odom`` with the correction so far applied (no update)."""
        ox, oy = self._offset
        if ox == 0.0 and oy == 0.0:
            return odom
        return msgspec.structs.replace(odom, x=odom.x - ox, y=odom.y - oy)

    def _shift(self, dx: float, dy: float) -> None:
        ox, oy = self._offset
        self._offset = (ox + dx, oy + dy)

    def _judge(self, odom: Odometry, sonar: SonarScan, geometry: SonarGeometry) -> None:
        cfg = self.config
        history = self._history
        history.append(_Sample(odom.stamp, odom.x, odom.y, odom.theta, sonar.ranges, sonar.valid))
        while len(history) > 1 and odom.stamp - history[1].stamp >= cfg.window:
            history.popleft()
        first = history[0]
        if odom.stamp - first.stamp < cfg.window:
            return  # not a whole window yet
        turned = abs(math.remainder(odom.theta - first.theta, 2.0 * math.pi))
        if turned > cfg.max_turn:
            self._set(False)
            return
        along = (odom.x - first.x) * math.cos(first.theta) + (odom.y - first.y) * math.sin(
            first.theta
        )
        if abs(along) < cfg.min_motion:
            self._set(False)  # standing (or nearly): nothing to contradict
            return
        contact = geometry.min_range + cfg.contact_range
        able = confirmed = 0
        for i, cosine in self._axial_sonars(geometry):
            if not (first.valid[i] and sonar.valid[i]):
                continue
            before, now = first.ranges[i], sonar.ranges[i]
            if max(before, now) >= sonar.max_range or min(before, now) <= contact:
                continue
            expected = -along * cosine
            if abs(expected) < cfg.min_expected:
                continue
            able += 1
            change = now - before
            if change * expected > 0.0 and abs(change) >= cfg.evidence * abs(expected):
                confirmed += 1
        if able:
            stalled = confirmed == 0
            if stalled and not self.stalled:  # the window's motion was never real
                self._shift(odom.x - first.x, odom.y - first.y)
            self._set(stalled)

    def _axial_sonars(self, geometry: SonarGeometry) -> list[tuple[int, float]]:
        """The sonars of ``geometry`` looking along the axis: (index, cosine of the angle),
        worked out once per ring geometry."""
        known, axial = self._axial
        if geometry is not known:
            axial = [
                (i, math.cos(angle))
                for i, angle in enumerate(geometry.angles)
                if abs(math.cos(angle)) >= self.config.axis_cosine
            ]
            self._axial = (geometry, axial)
        return axial

    def _set(self, stalled: bool) -> None:
        if stalled and not self.stalled:
            self.stalls += 1
        self.stalled = stalled

