"""``sspql inprocess``: the whole box-pushing task in one process, no Zenoh.

The simulated world and its sensors feed the controller's :class:`~controller.task.BoxPushTask`
tick by tick (search, approach, turn, push) until the box is in the goal, then the scene is
reset to a scenario and the next episode starts; the learners carry over between episodes.
Prints steps per episode per sub-task (learning steps for approach and turn, control ticks for
the rule-based search and push) and, with ``--out DIR``, writes ``DIR/inprocess.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from controller.learners import LearnerConfig, open_learners
from controller.node import ControllerNodeConfig, agent_specs, make_task
from controller.task import EpisodeEnd, PushRule, Subtask, presets
from controller.task.presets import TASKS, without
from sim.envs import TaskSimConfig
from sim.progress import ProgressBar
from sim.scene import scene
from sim.sensors import Camera, SonarRing, default_sonar_geometry
from sim.world import World

OUTCOMES = {
    "in goal": "the box is truly in the goal",
    "believed in goal": "the task believed the box in the goal and stopped; the truth says not",
    "tick limit": "the episode ran out of control ticks",
}
"""How a whole-task episode ends (the same words as ``sspql sim``'s summary)."""


@dataclass
class EpisodeReport:
    """One whole-task episode: what each sub-task took and whether the box got in."""

    episode: int
    scenario: str
    success: bool
    """The box is truly in the goal."""
    ticks: int
    ended: str = ""
    """One of :data:`OUTCOMES`."""
    approach_steps: list[int] = field(default_factory=list)
    """Learning steps of each approach episode (a failed turn or push starts another)."""
    turn_steps: list[int] = field(default_factory=list)
    search_ticks: int = 0
    push_ticks: int = 0
    pushes: list[str] = field(default_factory=list)
    """How each push ended: why it stopped driving, then its verdict."""
    box_to_wall: float = 0.0
    """Least distance (m) from the box's centre to a wall at the end."""

    def record(self, end: EpisodeEnd, push: PushRule) -> None:
        """Add one finished sub-task episode (``push``: the task's push rule, for its reason)."""
        if end.subtask is Subtask.APPROACH:
            self.approach_steps.append(end.steps)
        elif end.subtask is Subtask.TURN:
            self.turn_steps.append(end.steps)
        elif end.subtask is Subtask.SEARCH:
            self.search_ticks += end.ticks
        elif end.subtask is Subtask.PUSH:
            self.push_ticks += end.ticks
            stopped = f"{push.stopped}: " if push.stopped else ""
            self.pushes.append(f"{stopped}{push.reason or end.outcome}")


def task_setup(learner: str, seed: int, undone: tuple[str, ...] = ()) -> ControllerNodeConfig:
    """The controller configuration ``sspql sim`` runs with these options: ``learner`` for
    both sub-tasks (seeds ``seed`` and ``seed + 1``) on the robot's task with the ``undone``
    changes undone (:mod:`controller.task.presets`)."""
    config = without(ControllerNodeConfig(), undone)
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
    config: TaskSimConfig | None = None,
    progress: bool = True,
    on_report: Callable[[EpisodeReport], None] | None = None,
) -> list[EpisodeReport]:
    """Run ``episodes`` whole-task episodes, each in the scene :func:`sim.scene.scene` gives
    episode ``n`` of ``seed`` (as the simulated base does). An episode ends when the box is in
    the goal (the truth: ``success``), when the task believes it is (its estimates may be
    wrong) or after ``max_ticks`` control ticks. ``on_report`` gets each finished episode."""
    sim = config or TaskSimConfig()
    scene_config = msgspec.structs.replace(sim.scene, scenarios=scenarios)
    setup = task_setup(learner, seed, undone)
    world = World(sim.world)
    geometry = default_sonar_geometry()
    reports: list[EpisodeReport] = []
    bar = ProgressBar(episodes, "episodes") if progress else None
    with open_learners(agent_specs(setup), None) as learners:
        behaviour = make_task(setup, learners, geometry)
        behaviour.on_episode = lambda end: reports[-1].record(end, behaviour.push)
        for episode in range(episodes):
            start = scene(scene_config, seed, episode)
            world.reset(robot=start.robot, box=start.box, goal=start.goal, seed=start.world_seed)
            camera = Camera(sim.camera, seed=start.camera_seed)
            sonar = SonarRing(geometry, config=sim.sonar, seed=start.sonar_seed)
            report = EpisodeReport(episode, start.scenario, success=False, ticks=0)
            reports.append(report)
            while world.tick < max_ticks and not world.box_in_goal():
                scan = sonar.scan(world) if behaviour.needs_sonar else None
                command = behaviour.tick(world.odometry(), camera.observe(world), scan)
                if behaviour.done:
                    break
                world.step(command.linear, command.angular)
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
    report.ended = "in goal" if report.success else "believed in goal" if believed else "tick limit"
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
    parser.add_argument("--out", type=Path, default=None, help="write DIR/inprocess.json")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.max_ticks < 1:
        parser.error("--episodes and --max-ticks must be >= 1")
    if args.seed < 0:
        parser.error("--seed must be >= 0")
    try:
        reports = run(
            args.episodes,
            args.seed,
            learner=args.learner,
            undone=presets.undone(args.task),
            scenarios=tuple(name for name in args.scenarios.split(",") if name),
            max_ticks=args.max_ticks,
        )
    except ValueError as error:
        print(f"sspql inprocess: {error}", file=sys.stderr)
        return 2
    print(table(reports))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        data: dict[str, Any] = {
            "seed": args.seed,
            "learner": args.learner,
            "task": args.task,
            "episodes": [asdict(r) for r in reports],
        }
        (args.out / "inprocess.json").write_text(json.dumps(data, indent=1))
        print(f"wrote {args.out / 'inprocess.json'}")
    return 0
