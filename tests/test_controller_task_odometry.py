"""TrustedOdometry: odometry that the sonars contradict (a pinned robot) is taken back."""

from __future__ import annotations

import math

from controller.task.odometry import StallConfig, TrustedOdometry
from interfaces.messages import Odometry, SonarScan
from sim.sensors import default_sonar_geometry

GEOMETRY = default_sonar_geometry()


def odom(x: float, stamp: float) -> Odometry:
    return Odometry(x=x, y=0.0, theta=0.0, linear=0.1, angular=0.0, stamp=stamp)


def scan(ahead: float, behind: float, stamp: float) -> SonarScan:
    """A robot facing a wall ``ahead`` m away with another ``behind`` m behind it."""
    ranges = []
    for angle in GEOMETRY.angles:
        c = math.cos(angle)
        ranges.append(ahead / c if c > 0.7 else behind / -c if c < -0.7 else 5.0)
    n = len(ranges)
    return SonarScan(ranges=ranges, ages=[0.0] * n, valid=[True] * n, max_range=5.0, stamp=stamp)


def run(moving: bool, ticks: int = 30) -> tuple[TrustedOdometry, list[Odometry]]:
    """Odometry says 0.01 m forward per tick; the walls say the robot moves (or not)."""
    trusted, out = TrustedOdometry(), []
    for tick in range(ticks):
        x, stamp = 0.01 * tick, 0.1 * tick
        true_x = x if moving else 0.0
        sonar = scan(2.0 - true_x, 1.0 + true_x, stamp)
        out.append(trusted.update(odom(x, stamp), sonar, GEOMETRY))
    return trusted, out


def test_a_robot_the_sonars_see_moving_keeps_its_odometry() -> None:
    trusted, out = run(moving=True)
    assert not trusted.stalled and trusted.stalls == 0
    assert out[-1].x == 0.29


def test_a_pinned_robot_stops_moving_in_the_corrected_odometry() -> None:
    trusted, out = run(moving=False)
    assert trusted.stalled and trusted.stalls == 1
    window = StallConfig().window
    assert abs(out[-1].x) < 1e-9  # the window's motion and every tick after it taken back
    assert all(abs(o.x) <= 0.01 * (window / 0.1 + 1) for o in out)


def test_no_judgement_without_sonars_that_could_see_the_motion() -> None:
    trusted = TrustedOdometry()
    for tick in range(30):
        blind = SonarScan(ranges=[5.0] * 16, ages=[0.0] * 16, valid=[True] * 16, max_range=5.0,
                          stamp=0.1 * tick)
        trusted.update(odom(0.01 * tick, 0.1 * tick), blind, GEOMETRY)
    assert not trusted.stalled


def test_reset_forgets_the_correction() -> None:
    trusted, _ = run(moving=False)
    trusted.reset()
    assert trusted.corrected(odom(1.0, 5.0)).x == 1.0 and not trusted.stalled
