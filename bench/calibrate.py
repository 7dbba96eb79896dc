"""``sspql bench calibrate``: measure the simulated base's odometry calibration.

What a practitioner does once per robot (Borenstein and Feng's UMBmark, by tape measure and
protractor), done here against the simulator's truth: drive each of four moves many times on
even floor (forward and backward 1 m at the primitives' speed, a full turn on the spot either
way) and compare what truly happened with what the wheel encoders counted. The ratios, and
the yaw a straight drive adds per metre, are the fields of
:class:`controller.task.calibration.OdometryCalibration`; the command prints them with 95%
intervals over the runs, next to the calibration the controller uses by default
(``PerceptionConfig.calibration``), and the TOML section that sets them.

The simulator's slip is random and averages out over the runs; its floor patches (extra
slip, a random yaw) are left out, as one calibrates on an even floor.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np

from bench.stats import interval
from controller.task.calibration import OdometryCalibration
from controller.task.perception import PerceptionConfig
from interfaces.messages import Odometry
from sim.world import Pose, World, WorldConfig

SPEED = 0.15
"""Forward speed of the straight moves (m/s): the push's and the primitives' speed."""
TURN_RATE = 0.8
"""Yaw rate of the turns on the spot (rad/s)."""
DISTANCE = 1.0
"""Encoder distance of each straight move (m)."""

Move = tuple[float, float, int]
"""Command (m/s, rad/s) and the number of ticks it is held."""


def _moves(dt: float) -> dict[str, Move]:
    straight = round(DISTANCE / (SPEED * dt))
    turn = round(2.0 * math.pi / (TURN_RATE * dt))
    return {
        "forward": (SPEED, 0.0, straight),
        "backward": (-SPEED, 0.0, straight),
        "ccw": (0.0, TURN_RATE, turn),
        "cw": (0.0, -TURN_RATE, turn),
    }


def drive(world: World, move: Move, seed: int) -> tuple[float, float, float, float]:
    """Run ``move`` once from the room's centre; returns the true and the encoder-counted
    distance along the start heading (m) and angle turned (rad), summed tick by tick."""
    cfg = world.config
    centre = Pose(0.5 * cfg.room_width, 0.5 * cfg.room_height, 0.0)
    box = Pose(cfg.room_width - cfg.box_side, cfg.room_height - cfg.box_side, 0.0)
    world.reset(robot=centre, box=box, seed=seed)
    linear, angular, ticks = move
    true_turned = odom_turned = 0.0
    before, odom = world.robot, world.odometry()
    for _ in range(ticks):
        world.step(linear, angular)
        now, counted = world.robot, world.odometry()
        true_turned += math.remainder(now.theta - before.theta, 2.0 * math.pi)
        odom_turned += math.remainder(counted.theta - odom.theta, 2.0 * math.pi)
        before, odom = now, counted
    return _along(centre, world.robot), _along(centre, odom), true_turned, odom_turned


def _along(start: Pose, end: Pose | Odometry) -> float:
    """How far ``end`` lies from ``start`` along the start heading (m)."""
    return (end.x - start.x) * math.cos(start.theta) + (end.y - start.y) * math.sin(start.theta)


def measure(
    runs: int,
    seed: int,
    world_config: WorldConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, list[float]]:
    """Per calibration field, its value measured in each of ``runs`` runs (seeds ``seed`` on)."""
    config = msgspec.structs.replace(world_config or WorldConfig(), floor_patches=())
    world = World(config)
    moves = _moves(config.dt)
    values: dict[str, list[float]] = {name: [] for name in OdometryCalibration.__struct_fields__}
    for run in range(runs):
        forward = drive(world, moves["forward"], seed + run)
        backward = drive(world, moves["backward"], seed + run)
        ccw = drive(world, moves["ccw"], seed + run)
        cw = drive(world, moves["cw"], seed + run)
        values["forward_gain"].append(forward[0] / forward[1])
        values["backward_gain"].append(backward[0] / backward[1])
        values["turn_gain_ccw"].append(ccw[2] / ccw[3])
        values["turn_gain_cw"].append(cw[2] / cw[3])
        # A straight drive turns only by the drift: its true angle over its true distance.
        values["yaw_per_metre"].append(forward[2] / forward[0])
        if progress is not None:
            progress(f"run {run + 1}/{runs}")
    return values


def report(
    values: dict[str, list[float]], used: OdometryCalibration
) -> dict[str, dict[str, float]]:
    """Mean, 95% interval and the value in use, per field."""
    table: dict[str, dict[str, float]] = {}
    for name, runs in values.items():
        mean, low, high = interval(np.asarray(runs))
        table[name] = {
            "mean": float(mean),
            "low": float(low),
            "high": float(high),
            "used": float(getattr(used, name)),
        }
    return table


def main(argv: list[str]) -> int:
    """Measure, print the table and the TOML section; exit 1 when the controller's default
    calibration is off the measured one by more than ``--tolerance``."""
    parser = argparse.ArgumentParser(
        prog="sspql bench calibrate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--runs", type=int, default=100, help="runs of each move (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first run")
    parser.add_argument(
        "--tolerance",
        type=float,
        default=0.005,
        help="largest difference of a used value from the measured mean",
    )
    parser.add_argument("--out", type=Path, help="write calibration.json here")
    args = parser.parse_args(argv)
    if args.runs < 2:
        parser.error("--runs must be at least 2 (an interval needs two runs)")
    values = measure(
        args.runs, args.seed, progress=lambda line: print(f"\r{line}", end="", flush=True)
    )
    print()
    table = report(values, PerceptionConfig().calibration)
    off = []
    print(f"{'field':>14}  {'measured (95% interval)':>28}  {'used':>7}")
    for name, row in table.items():
        print(
            f"{name:>14}  {row['mean']:>8.4f} [{row['low']:.4f}, {row['high']:.4f}]  "
            f"{row['used']:>7.3f}"
        )
        if abs(row["used"] - row["mean"]) > args.tolerance:
            off.append(name)
    print("\n[controller.perception.calibration]")
    for name, row in table.items():
        print(f"{name} = {row['mean']:.3f}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "calibration.json"
        path.write_text(
            json.dumps({"runs": args.runs, "seed": args.seed, "fields": table}, indent=2)
        )
        print(f"\nwrote {path}")
    if off:
        print(f"\nthe default calibration is off the measured one in: {', '.join(off)}")
        return 1
    print(f"\nthe default calibration agrees with the measured one (within {args.tolerance})")
    return 0
