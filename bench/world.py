"""``sspql bench world``: simulator throughput (ticks per second, sensor readings per second).

Target: ``World.step`` at >= 20,000 ticks/s without sensors on one core, so learning runs
of many seeds are bounded by the learner, not the world.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

from sim.sensors import Camera, SonarRing
from sim.world import Pose, World

TARGET_STEPS_PER_S = 20_000.0


def _rate(count: int, work: Callable[[], object]) -> float:
    """Calls per second of ``work`` over ``count`` calls."""
    start = time.perf_counter()
    for _ in range(count):
        work()
    return count / (time.perf_counter() - start)


def measure(ticks: int, seed: int = 0) -> dict[str, float]:
    """Rates (per second) of free driving, pushing the box, a sonar scan, a camera frame."""
    world = World(seed=seed)
    rates: dict[str, float] = {}
    world.reset(robot=Pose(1.0, 3.0, 0.0), box=Pose(2.0, 2.0, 0.0))
    phase = iter(range(ticks))
    rates["step_free"] = _rate(ticks, lambda: world.step(0.3, math.sin(0.01 * next(phase))))
    world.reset(robot=Pose(0.5, 2.0, 0.0), box=Pose(0.9, 2.0, 0.0))
    pushes = min(ticks, 120)  # 120 ticks at 0.3 m/s push the box about 3.5 m
    rates["step_pushing"] = _rate(pushes, lambda: world.step(0.3, 0.0))
    world.reset(robot=Pose(1.0, 2.0, 0.0), box=Pose(2.0, 2.0, 0.0))
    readings = max(ticks // 20, 1)
    ring = SonarRing(seed=seed)
    rates["sonar_scan"] = _rate(readings, lambda: ring.scan(world))
    camera = Camera(seed=seed)
    rates["camera_observe"] = _rate(readings, lambda: camera.observe(world))
    return rates


def main(argv: list[str]) -> int:
    """Print the rates; exit 1 when free stepping misses the target."""
    parser = argparse.ArgumentParser(prog="sspql bench world", description=__doc__)
    parser.add_argument("--ticks", type=int, default=100_000, help="ticks of free driving")
    args = parser.parse_args(argv)
    rates = measure(args.ticks)
    for name, rate in rates.items():
        print(f"{name:>15}: {rate:>10,.0f} /s")
    met = rates["step_free"] >= TARGET_STEPS_PER_S
    print(f"target step_free >= {TARGET_STEPS_PER_S:,.0f}/s: {'met' if met else 'MISSED'}")
    return 0 if met else 1
