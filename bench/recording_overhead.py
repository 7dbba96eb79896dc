"""``sspql bench recording``: what Rerun logging costs a lockstep run, and the file it makes.

Runs the same seeded lockstep run with recording off and to a file, alternating, ``--rounds``
times each, in this one invocation, and reports the median lockstep ticks per second of each,
the slowdown (target: under 3%), the processes' processor time per tick (which load from
other work on a shared machine changes much less than the rates) and the ``.rrd`` size per
1000 ticks. Two modes:

- ``service`` (default): ``sspql sim``, the controller and the simulated base as two
  processes on loopback Zenoh, ``--episodes`` episodes of at most ``--episode-ticks`` ticks;
  ticks per second as the launcher's summary counts them (episode time, no start-up). Each
  node only queues what it records; its recorder process (:mod:`runtime.recording.process`)
  renders and writes it, and its processor time is counted beside the node's.
- ``inprocess``: the same World, sensors, BoxPushTask, SSPQL agents and recorders in one
  loop (:func:`lockstep_run`), the scene reset every ``--episode-ticks`` ticks: every
  microsecond of logging is on the critical path, so this is the pessimistic figure.

Same seed, same run: recording never changes what the robot does. Results go to
``DIR/recording.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import msgspec

from controller.config import ControllerConfig
from controller.learners import LearnerConfig, agent_specs, open_learners
from controller.node import make_task
from controller.recorder import task_recording
from controller.results import ControllerResult
from controller.runlog import RunLogWriter
from controller.task import EpisodeEnd, TaskConfig, Transition
from interfaces.messages import EpisodeStart
from runtime.options import refuse, writable_dir
from runtime.recording.names import APP_ID
from runtime.recording.sinks import init, new_recording_id
from runtime.recording.stream import Recording
from sim.base_node import SimBaseResult
from sim.launch import SimRunConfig, read_result, result_path, run_sim
from sim.recorder import SimRecorder
from sim.sensors import Camera, SonarRing
from sim.world import SCENARIOS, World

TARGET_SLOWDOWN = 0.03
"""Largest accepted fraction by which recording slows the lockstep loop."""


@dataclass
class LockstepRun:
    """What one in-process lockstep run did: ticks, learning steps, episode ends, wall time."""

    ticks: int
    steps: list[Transition]
    ends: list[EpisodeEnd]
    wall_s: float = 0.0


def lockstep_run(
    rec: Recording,
    *,
    ticks: int,
    episode_ticks: int,
    seed: int = 0,
    task_config: TaskConfig | None = None,
    runlog: RunLogWriter | None = None,
) -> LockstepRun:
    """The task in one process, stepping the world once per control tick, recording to
    ``rec`` (closed at the end: the time to flush is part of the run's wall time) and to
    ``runlog`` when given (left open: its caller closes it). The task and its learners are
    the robot's (:func:`controller.node.make_task` over the default :class:`ControllerConfig`,
    learners seeded ``seed`` and ``seed + 1``)."""
    config = ControllerConfig(approach=LearnerConfig(seed=seed), turn=LearnerConfig(seed=seed + 1),
                              task=task_config or TaskConfig())
    with open_learners(agent_specs(config), None) as learners:  # the robot's, in memory
        task = make_task(config, learners, None)
        world = World(seed=seed)
        sonar, camera = SonarRing(seed=seed + 2), Camera(seed=seed + 3)
        sim = SimRecorder(rec, world.config)
        hooks = task_recording(rec, task, sonar_angles=sonar.geometry.angles, runlog=runlog)
        hooks.on_geometry(sonar.geometry)
        run = LockstepRun(ticks, [], [])

        def on_step(transition: Transition) -> None:
            run.steps.append(transition)
            hooks.on_step(transition)

        def on_episode(end: EpisodeEnd) -> None:
            run.ends.append(end)
            hooks.on_episode(end)

        task.on_step, task.on_episode = on_step, on_episode
        dt = world.config.dt
        started = time.perf_counter()
        for tick in range(ticks):
            if tick % episode_ticks == 0:
                episode = tick // episode_ticks
                name = "ab"[episode % 2]
                scenario = SCENARIOS[name]
                world.reset(robot=scenario.robot, box=scenario.box, goal=scenario.goal)
                task.reset()
                sim.on_episode(EpisodeStart(episode, name, tick, False, tick * dt))
            stamp = {"tick": tick, "stamp": tick * dt}  # run-wide time, as the base publishes
            odom = msgspec.structs.replace(world.odometry(), **stamp)
            scan = msgspec.structs.replace(sonar.scan(world), **stamp)
            blobs = msgspec.structs.replace(camera.observe(world), **stamp)
            sim.on_tick(tick * dt, world.robot, world.box, world.goal)
            command = task.tick(odom, blobs, scan)
            hooks.tick(odom, blobs, scan, msgspec.structs.replace(command, **stamp))
            world.step(command.linear, command.angular)
        rec.close()
    run.wall_s = time.perf_counter() - started
    return run


@dataclass
class Round:
    """One measured run: its sink, ticks, lockstep rate, learning steps, file size and the
    processor time per tick (us, all threads) of each process (service: controller and base;
    in process: the one), which other load on the machine does not change much."""

    sink: str
    ticks: int
    ticks_per_s: float
    learning_steps: int
    rrd_bytes: int
    cpu_us_per_tick: dict[str, float]


def service_round(directory: Path, sink: str, *, episodes: int, episode_ticks: int,
                  seed: int) -> Round:
    """``sspql sim`` with ``sink``; the rate its summary reports."""
    config = SimRunConfig(out=str(directory), episodes=episodes, seed=seed,
                          max_episode_ticks=episode_ticks, rerun=sink, log_level="WARNING")
    summary = run_sim(config)
    steps = sum(sum(summary["steps"][name]) for name in ("approach", "turn"))
    run, ticks = Path(summary["run_dir"]), sum(summary["ticks"])
    return Round(sink, ticks, summary["ticks_per_s"], steps, _size(run / "recording.rrd"),
                 _cpu_us_per_tick(run, ticks))


def _cpu_us_per_tick(run: Path, ticks: int) -> dict[str, float]:
    """Processor time per tick (us) of each node of the run in ``run`` and of its recorder
    process (when it records: rendering and writing happen there), from its result."""
    cpu = {}
    kinds: tuple[tuple[str, type[ControllerResult] | type[SimBaseResult]], ...] = (
        ("controller", ControllerResult), ("sim-base", SimBaseResult))
    for node, kind in kinds:
        result = read_result(result_path(run, node), kind)
        if result is None:
            raise RuntimeError(f"{node} wrote no result in {run}")
        cpu[node] = result.cpu_s * 1e6 / ticks
        if result.recorder_cpu_s:
            cpu[f"{node} recorder"] = result.recorder_cpu_s * 1e6 / ticks
    return cpu


def inprocess_round(directory: Path, sink: str, *, episodes: int, episode_ticks: int,
                    seed: int) -> Round:
    """:func:`lockstep_run` with ``sink``; ticks per wall second including the final flush."""
    rec = init(APP_ID, new_recording_id(), sink, out_dir=directory)
    ticks = episodes * episode_ticks
    cpu = time.process_time()
    run = lockstep_run(rec, ticks=ticks, episode_ticks=episode_ticks, seed=seed)
    cpu_us = (time.process_time() - cpu) * 1e6 / ticks
    return Round(sink, ticks, ticks / run.wall_s, len(run.steps),
                 _size(directory / "recording.rrd"), {"inprocess": cpu_us})


MODES = {"service": service_round, "inprocess": inprocess_round}


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


@dataclass
class Result:
    """Medians and bests over the rounds, the slowdowns, the file size, and every round.

    The best of several runs is the usual estimate of what a machine does undisturbed (other
    load only ever slows a run down); the median shows what it did here.
    """

    mode: str
    off_ticks_per_s: float
    on_ticks_per_s: float
    slowdown: float
    cpu_us_per_tick_off: float
    cpu_us_per_tick_on: float
    """Medians of the processes' processor time per tick, summed over the processes."""
    best_off_ticks_per_s: float
    best_on_ticks_per_s: float
    best_slowdown: float
    rrd_bytes_per_1000_ticks: float
    rounds: list[Round]


def measure(out: Path, *, mode: str, rounds: int, episodes: int, episode_ticks: int,
            seed: int) -> Result:
    """Alternate off and file runs ``rounds`` times each; the medians and the size."""
    run_round = MODES[mode]
    done: list[Round] = []
    for index in range(rounds):
        for sink in ("off", "file"):
            done.append(run_round(out / f"{sink}{index}", sink, episodes=episodes,
                                  episode_ticks=episode_ticks, seed=seed))
    off = [r.ticks_per_s for r in done if r.sink == "off"]
    on = [r.ticks_per_s for r in done if r.sink == "file"]
    median_off, median_on = statistics.median(off), statistics.median(on)
    size = statistics.median(r.rrd_bytes * 1000 / r.ticks for r in done if r.sink == "file")
    cpu_off, cpu_on = (statistics.median(sum(r.cpu_us_per_tick.values()) for r in done
                                         if r.sink == sink) for sink in ("off", "file"))
    return Result(mode, median_off, median_on, 1.0 - median_on / median_off, cpu_off, cpu_on,
                  max(off), max(on), 1.0 - max(on) / max(off), size, done)


def main(argv: list[str]) -> int:
    """Print the figures, write ``DIR/recording.json``; exit 1 when the target is missed."""
    parser = argparse.ArgumentParser(prog="sspql bench recording", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--mode", choices=sorted(MODES), default="service")
    parser.add_argument("--rounds", type=int, default=3, help="runs with recording off and on")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per run")
    parser.add_argument("--episode-ticks", type=int, default=1500, help="ticks per episode")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if min(args.rounds, args.episodes, args.episode_ticks) < 1:
        parser.error("--rounds, --episodes and --episode-ticks must be >= 1")
    try:
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    result = measure(args.out, mode=args.mode, rounds=args.rounds, episodes=args.episodes,
                     episode_ticks=args.episode_ticks, seed=args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "recording.json").write_text(json.dumps(asdict(result), indent=2) + "\n")
    met = result.slowdown < TARGET_SLOWDOWN
    ticks = result.rounds[0].ticks
    print(f"{args.mode}, {ticks} ticks per run, {args.rounds} runs each (median, best):")
    print(f"  recording off: {result.off_ticks_per_s:,.0f}, "
          f"{result.best_off_ticks_per_s:,.0f} ticks/s")
    print(f"  recording on:  {result.on_ticks_per_s:,.0f}, "
          f"{result.best_on_ticks_per_s:,.0f} ticks/s")
    print(f"  processor time per tick (all processes): off {result.cpu_us_per_tick_off:,.0f} us, "
          f"on {result.cpu_us_per_tick_on:,.0f} us; load average {os.getloadavg()[0]:.1f}")
    print(f"  slowdown: {100 * result.slowdown:.1f}%, {100 * result.best_slowdown:.1f}% "
          f"(target < {100 * TARGET_SLOWDOWN:.0f}% on the median: {'met' if met else 'MISSED'})")
    print(f"  .rrd size: {result.rrd_bytes_per_1000_ticks / 1024:,.0f} KiB per 1000 ticks "
          f"({result.rounds[0].learning_steps} learning steps per run)")
    return 0 if met else 1
