"""``sspql inprocess``: the whole box-pushing task in one process, no Zenoh.

The simulated world and its sensors feed the controller's :class:`~controller.task.BoxPushTask`
tick by tick (search, approach, turn, push) until the box is in the goal, then the scene is
reset to a scenario and the next episode starts; the learners carry over between episodes.
Prints steps per episode per sub-task (learning steps for approach and turn, control ticks for
the rule-based search and push). With ``--out DIR`` each run writes into a new numbered folder
``RUN = DIR/runs/NNN`` (:mod:`runtime.runs`): ``RUN/episodes.jsonl``, a line appended as
each episode ends, and ``RUN/summary.json`` at the end, also when the run is interrupted
(SIGINT, SIGTERM: ``ended`` says so), so no finished episode is ever lost.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import msgspec

from controller.config import ControllerConfig
from controller.learners import LearnerConfig, agent_specs, open_learners
from controller.node import make_task
from controller.outcomes import BELIEVED, GOAL, LIMIT, push_line, push_outcome, settle_pushes
from controller.task import EpisodeEnd, PushRule, Subtask, presets
from controller.task.presets import TASKS, without
from interfaces.messages import CmdVel, Odometry
from runtime.options import check_at_least, refuse, writable_dir
from runtime.runs import append_record, new_run, write_atomically
from sim.base_node import SimBaseConfig
from sim.launch import scenario_names
from sim.progress import ProgressBar
from sim.scene import RunClock, reset_world, scene
from sim.sensors import Camera, SonarRing, default_sonar_geometry
from sim.world import World


@dataclass
class EpisodeReport:
    """One whole-task episode: what each sub-task took and whether the box got in."""

    episode: int
    scenario: str
    success: bool
    """The box is truly in the goal."""
    ticks: int
    ended: str = ""
    """How it ended: "in goal", "believed in goal" or "tick limit" (the words of ``sspql sim``:
    :data:`controller.outcomes.OUTCOMES`)."""
    approach_steps: list[int] = field(default_factory=list)
    """Learning steps of each approach episode (a failed turn or push starts another)."""
    turn_steps: list[int] = field(default_factory=list)
    search_ticks: int = 0
    """Control ticks spent in search, also one the episode's end cut (as the controller
    counts them: a search for the estimates approach asks for is approach's)."""
    push_ticks: int = 0
    pushes: list[str] = field(default_factory=list)
    """How each push ended: why it stopped driving, then its verdict."""
    push_outcomes: list[str] = field(default_factory=list)
    """Each push's outcome, one of :data:`controller.outcomes.PUSH_OUTCOMES`."""
    box_to_wall: float = 0.0
    """Least distance (m) from the box's centre to a wall at the end."""

    def count_tick(self, subtask: Subtask) -> None:
        """One control tick spent in ``subtask`` (the sub-task the tick began in)."""
        if subtask is Subtask.SEARCH:
            self.search_ticks += 1
        elif subtask is Subtask.PUSH:
            self.push_ticks += 1

    def record(self, end: EpisodeEnd, push: PushRule) -> None:
        """Add one finished sub-task episode (``push``: the task's push rule, for its reason)."""
        if end.subtask is Subtask.APPROACH:
            self.approach_steps.append(end.steps)
        elif end.subtask is Subtask.TURN:
            self.turn_steps.append(end.steps)
        elif end.subtask is Subtask.PUSH:
            stopped = f"{push.stopped}: " if push.stopped else ""
            self.pushes.append(f"{stopped}{push.reason or end.outcome}")
            self.push_outcomes.append(push_outcome(end.outcome, refused=push.refused))



def task_setup(learner: str, seed: int, undone: tuple[str, ...] = ()) -> ControllerConfig:
    """The controller configuration ``sspql sim`` runs with these options: ``learner`` for
    both sub-tasks (seeds ``seed`` and ``seed + 1``) on the robot's task with the ``undone``
    changes undone (:mod:`controller.task.presets`)."""
    config = without(ControllerConfig(), undone)
    return msgspec.structs.replace(
        config, approach=LearnerConfig(learner, seed), turn=LearnerConfig(learner, seed + 1)
    )


def run(
    episodes: int,
    seed: int,
    *,
    learner: str = "sspql",
    undone: tuple[str, ...] = (),
    scenarios: tuple[str, ...] = ("a", "b"),
    max_ticks: int = 30_000,
    base: SimBaseConfig | None = None,
    progress: bool = True,
    on_report: Callable[[EpisodeReport], None] | None = None,
    on_tick: Callable[[Odometry, CmdVel], None] | None = None,
) -> list[EpisodeReport]:
    """Run ``episodes`` whole-task episodes, each in the scene :func:`sim.scene.scene` gives
    episode ``n`` of ``seed``, its samples stamped on the run's clock (both as the simulated
    base does: a ``sspql sim`` run with the same seed and tick limit gives the same episodes, to
    the last bit of every command). An episode ends when the box is in the goal (the truth:
    ``success``), when the task believes it is (its estimates may be wrong) or after
    ``max_ticks`` control ticks. ``on_report`` gets each finished episode; ``on_tick`` each
    tick's odometry and the command the task answered it with (to debug a run tick by tick).
    ``base``: the world, sensors and scene, as the simulated base node takes them (its
    ``seed`` and ``scene.scenarios`` are this run's ``seed`` and ``scenarios``); the task is
    the controller's configuration (:func:`task_setup`), as ``sspql sim`` runs it."""
    sim = base or SimBaseConfig()
    scene_config = msgspec.structs.replace(sim.scene, scenarios=scenarios)
    setup = task_setup(learner, seed, undone)
    world = World(sim.world)
    clock = RunClock(sim.world.dt)
    geometry = default_sonar_geometry()
    reports: list[EpisodeReport] = []
    bar = ProgressBar(episodes, "episodes") if progress else None
    with open_learners(agent_specs(setup), None) as learners:
        behaviour = make_task(setup, learners, geometry)
        behaviour.on_episode = lambda end: reports[-1].record(end, behaviour.push)
        for episode in range(episodes):
            start = scene(scene_config, seed, episode)
            reset_world(world, start)
            clock.advance()  # the episode's first tick, as the base starts it
            camera = Camera(sim.camera, seed=start.camera_seed)
            sonar = SonarRing(geometry, config=sim.sonar, seed=start.sonar_seed)
            report = EpisodeReport(episode, start.scenario, success=False, ticks=0)
            reports.append(report)
            while world.tick < max_ticks and not world.box_in_goal():
                scan = clock.stamp(sonar.scan(world)) if behaviour.needs_sonar else None
                odom = clock.stamp(world.odometry())
                subtask = behaviour.subtask
                command = behaviour.tick(odom, clock.stamp(camera.observe(world)), scan)
                report.count_tick(subtask)
                if on_tick is not None:
                    on_tick(odom, command)
                if behaviour.done:
                    break
                world.step(command.linear, command.angular)
                clock.advance()
            believed = behaviour.done
            behaviour.reset()  # as the controller ends an episode: a running sub-task is cut
            _finish(report, world, believed=believed)
            if on_report is not None:
                on_report(report)
            if bar is not None:
                bar.update(label=f"episode {episode}: {report.ended}")
    if bar is not None:
        bar.close()
    return reports


def _finish(report: EpisodeReport, world: World, *, believed: bool) -> None:
    """Fill in how the episode ended from the world's truth."""
    report.success, report.ticks = world.box_in_goal(), world.tick
    report.ended = GOAL if report.success else BELIEVED if believed else LIMIT
    settle_pushes(report.push_outcomes, success=report.success)
    box, cfg = world.box, world.config
    report.box_to_wall = min(box.x, box.y, cfg.room_width - box.x, cfg.room_height - box.y)


def table(reports: list[EpisodeReport]) -> str:
    """Steps per episode per sub-task, one line per episode."""
    lines = [
        "episode scenario ended             ticks  search(ticks)  approach(steps)  turn(steps)"
        "  push(ticks)  pushes"
    ]
    for r in reports:
        lines.append(
            f"{r.episode:7d} {r.scenario:>8} {r.ended:<16} {r.ticks:6d} {r.search_ticks:14d} "
            f"{sum(r.approach_steps):16d} {sum(r.turn_steps):12d} {r.push_ticks:12d}  "
            f"{len(r.pushes):6d}"
        )
    return "\n".join(lines)


class Records:
    """A run's records in its run folder: ``episodes.jsonl`` appended as each episode ends,
    ``summary.json`` (every finished episode, and how the run ended) written at the end."""

    def __init__(self, run_dir: Path, header: dict[str, Any]) -> None:
        self.run_dir = run_dir
        self.header = header
        self.reports: list[EpisodeReport] = []

    def add(self, report: EpisodeReport) -> None:
        """Keep one finished episode (on disk at once: a crash after it does not lose it)."""
        self.reports.append(report)
        append_record(self.run_dir / "episodes.jsonl", asdict(report))

    def finish(self, ended: str) -> Path:
        """Write ``summary.json`` with ``ended`` ("finished", "interrupted"); returns its path."""
        path = self.run_dir / "summary.json"
        data = {**self.header, "ended": ended, "run_dir": str(self.run_dir),
                "episodes": [asdict(r) for r in self.reports]}
        write_atomically(path, json.dumps(data, indent=1).encode() + b"\n")
        return path


class Stopped(Exception):
    """SIGTERM arrived (raised by its handler, as SIGINT raises KeyboardInterrupt)."""


def _raise_stopped(_signum: int, _frame: FrameType | None) -> None:
    raise Stopped


def main(argv: list[str]) -> int:
    """``sspql inprocess --episodes E --seed S [--out DIR]``."""
    parser = argparse.ArgumentParser(prog="sspql inprocess", description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=5, help="whole-task episodes")
    parser.add_argument("--seed", type=int, default=0, help="seed of the world and the learners")
    parser.add_argument("--learner", default="sspql", help="learner name (sspql, qlearning)")
    parser.add_argument(
        "--task", default="robot", choices=TASKS, help="the robot's task or the paper's"
    )
    parser.add_argument("--scenarios", default="a,b", help="scenarios cycled per episode")
    parser.add_argument(
        "--max-ticks", type=int, default=30_000, help="control ticks before an episode gives up"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="write DIR/runs/NNN/{episodes.jsonl,summary.json}"
    )
    args = parser.parse_args(argv)
    try:
        check_at_least("--episodes", args.episodes, 1)
        check_at_least("--max-ticks", args.max_ticks, 1)
        check_at_least("--seed", args.seed, 0)
        scenarios = scenario_names(args.scenarios)
        try:
            LearnerConfig(args.learner)
        except ValueError as error:
            raise ValueError(f"--learner: {error}") from None
        run_dir = new_run(writable_dir("--out", args.out)) if args.out is not None else None
    except ValueError as error:
        return refuse(parser.prog, error)
    header = {"seed": args.seed, "learner": args.learner, "task": args.task,
              "scenarios": list(scenarios), "max_ticks": args.max_ticks}
    records = Records(run_dir, header) if run_dir is not None else None
    previous = signal.signal(signal.SIGTERM, _raise_stopped)
    try:
        reports = run(
            args.episodes,
            args.seed,
            learner=args.learner,
            undone=presets.undone(args.task),
            scenarios=scenarios,
            max_ticks=args.max_ticks,
            on_report=records.add if records is not None else None,
        )
    except (KeyboardInterrupt, Stopped) as stop:
        signum = signal.SIGTERM if isinstance(stop, Stopped) else signal.SIGINT
        kept = f"; finished episodes in {records.finish('interrupted')}" if records else ""
        print(f"\nsspql inprocess: stopped by {signum.name}{kept}", file=sys.stderr)
        return 128 + signum
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(table(reports))
    print(push_line(p for r in reports for p in r.push_outcomes))
    if records is not None:
        print(f"wrote {records.finish('finished')}")
    return 0
