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
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.task import (
    BoxPushTask,
    EpisodeEnd,
    Perception,
    PrimitiveExecutor,
    SearchRule,
    SonarGuard,
    Subtask,
    TaskConfig,
    make_approach_agent,
    make_turn_agent,
)
from sim.envs import TaskSimConfig, jittered
from sim.progress import ProgressBar
from sim.sensors import Camera, SonarRing
from sim.world import SCENARIOS, World


@dataclass
class EpisodeReport:
    """One whole-task episode: what each sub-task took and whether the box got in."""

    episode: int
    scenario: str
    success: bool
    """The box is truly in the goal."""
    ticks: int
    ended: str = ""
    """"in goal", "task done" (the estimates said so, the truth did not) or "tick limit"."""
    approach_steps: list[int] = field(default_factory=list)
    """Learning steps of each approach episode (a failed turn or push starts another)."""
    turn_steps: list[int] = field(default_factory=list)
    search_ticks: int = 0
    push_ticks: int = 0

    def record(self, end: EpisodeEnd) -> None:
        """Add one finished sub-task episode."""
        if end.subtask is Subtask.APPROACH:
            self.approach_steps.append(end.steps)
        elif end.subtask is Subtask.TURN:
            self.turn_steps.append(end.steps)
        elif end.subtask is Subtask.SEARCH:
            self.search_ticks += end.ticks
        elif end.subtask is Subtask.PUSH:
            self.push_ticks += end.ticks


def scenarios(choice: str) -> Iterator[str]:
    """The scenario names episode after episode: one of them, or "a" and "b" alternating."""
    while True:
        if choice == "alternate":
            yield from ("a", "b")
        else:
            yield choice


def run(
    episodes: int,
    seed: int,
    *,
    learner: str = "sspql",
    scenario: str = "alternate",
    max_ticks: int = 30_000,
    config: TaskSimConfig | None = None,
    progress: bool = True,
) -> list[EpisodeReport]:
    """Run ``episodes`` whole-task episodes. An episode ends when the box is in the goal (the
    truth: ``success``), when the task believes it is (its estimates may be wrong) or after
    ``max_ticks`` control ticks."""
    cfg = config or TaskSimConfig()
    seeds = np.random.SeedSequence(seed).generate_state(4)
    rng = np.random.default_rng(seeds[0])
    world = World(cfg.world, seed=int(seeds[1]))
    camera = Camera(cfg.camera, seed=int(seeds[2]))
    sonar = SonarRing(config=cfg.sonar, seed=int(seeds[3]))
    perception = Perception(cfg.perception)
    executor = PrimitiveExecutor(cfg.primitives, guard=SonarGuard(sonar.geometry, cfg.guard))
    reports: list[EpisodeReport] = []
    task = BoxPushTask(
        make_approach_agent(learner, seed=seed, discretiser=perception.discretiser),
        make_turn_agent(learner, seed=seed + 1),
        config=TaskConfig(),
        perception=perception,
        executor=executor,
        search=SearchRule(executor, cfg.search),
        on_episode=lambda end: reports[-1].record(end),  # a reset reports to the last one
    )
    bar = ProgressBar(episodes, "episodes") if progress else None
    names = scenarios(scenario)
    for episode in range(episodes):
        name = next(names)
        start = SCENARIOS[name]
        robot = jittered(start.robot, rng, cfg.jitter_position, cfg.jitter_heading)
        box = jittered(start.box, rng, cfg.jitter_position, cfg.jitter_heading)
        world.reset(robot=robot, box=box, goal=start.goal)
        task.reset()
        reports.append(EpisodeReport(episode, name, success=False, ticks=0))
        while world.tick < max_ticks:
            odom = world.odometry()
            scan = sonar.scan(world) if executor.needs_sonar else None
            command = task.tick(odom, camera.observe(world), scan)
            world.step(command.linear, command.angular)
            if world.box_in_goal() or task.done:
                break
        report = reports[-1]
        report.success, report.ticks = world.box_in_goal(), world.tick
        report.ended = "in goal" if report.success else "task done" if task.done else "tick limit"
        if bar is not None:
            bar.update(label=f"episode {episode}: {report.ended}")
    if bar is not None:
        bar.close()
    return reports


def table(reports: list[EpisodeReport]) -> str:
    """Steps per episode per sub-task, one line per episode."""
    lines = [
        "episode scenario ended       ticks  search(ticks)  approach(steps)  turn(steps)"
        "  push(ticks)"
    ]
    for r in reports:
        lines.append(
            f"{r.episode:7d} {r.scenario:>8} {r.ended:<10} {r.ticks:6d} {r.search_ticks:14d} "
            f"{sum(r.approach_steps):16d} {sum(r.turn_steps):12d} {r.push_ticks:12d}"
        )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """``sspql inprocess --episodes E --seed S [--out DIR]``."""
    parser = argparse.ArgumentParser(prog="sspql inprocess", description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=5, help="whole-task episodes")
    parser.add_argument("--seed", type=int, default=0, help="seed of the world and the learners")
    parser.add_argument("--learner", default="sspql", help="learner name (sspql, qlearning)")
    parser.add_argument(
        "--scenario", default="alternate", choices=["a", "b", "alternate"], help="start scenario"
    )
    parser.add_argument(
        "--max-ticks", type=int, default=30_000, help="control ticks before an episode gives up"
    )
    parser.add_argument("--out", type=Path, default=None, help="write DIR/inprocess.json")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.max_ticks < 1:
        parser.error("--episodes and --max-ticks must be >= 1")
    try:
        reports = run(
            args.episodes,
            args.seed,
            learner=args.learner,
            scenario=args.scenario,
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
            "episodes": [asdict(r) for r in reports],
        }
        (args.out / "inprocess.json").write_text(json.dumps(data, indent=1))
        print(f"wrote {args.out / 'inprocess.json'}")
    return 0
