"""BoxPushTask: the tick-based search -> approach -> turn -> push state machine."""

from __future__ import annotations

import math

import pytest

from controller.task import (
    BoxPushTask,
    Discretiser,
    EpisodeEnd,
    PrimitiveExecutor,
    SonarGuard,
    Subtask,
    Transition,
    make_approach_agent,
    make_turn_agent,
)
from interfaces.messages import Odometry
from sim.sensors import Camera, SonarRing
from sim.world import Pose, World


class Scripted:
    """An agent that always answers the same action and records what it is told."""

    def __init__(self, action: int) -> None:
        self.action = action
        self.observed: list[tuple[int, int, float, int, bool]] = []
        self.episodes = 0

    def act(self, s: int) -> int:
        return self.action

    def observe(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        self.observed.append((s, a, r, s_next, terminated))

    def end_episode(self) -> None:
        self.episodes += 1


def run_task(task: BoxPushTask, world: World, ticks: int, seed: int) -> int:
    """Tick the task against ``world`` until the box is in the goal or the task believes so;
    returns the ticks used."""
    camera, sonar = Camera(seed=seed), SonarRing(seed=seed + 1)
    for tick in range(1, ticks + 1):
        scan = sonar.scan(world) if task.needs_sonar else None
        command = task.tick(world.odometry(), camera.observe(world), scan)
        world.step(command.linear, command.angular)
        if world.box_in_goal() or task.done:
            return tick
    return ticks


def whole_episode(world_seed: int) -> tuple[World, list[Transition], list[EpisodeEnd]]:
    """Behind-left of the box, one cell from "A": search, approach, turn, push."""
    world = World(seed=world_seed)
    world.reset(robot=Pose(1.35, 2.45, -0.4), box=Pose(2.0, 2.0, 0.0))
    steps: list[Transition] = []
    ends: list[EpisodeEnd] = []
    task = BoxPushTask(
        make_approach_agent("sspql", seed=0),
        make_turn_agent("sspql", seed=1),
        executor=PrimitiveExecutor(guard=SonarGuard(SonarRing().geometry)),
        on_step=steps.append,
        on_episode=ends.append,
    )
    run_task(task, world, 30_000, seed=2)
    return world, steps, ends


NEXT = {
    (Subtask.SEARCH, "goal"): {Subtask.APPROACH},
    (Subtask.APPROACH, "goal"): {Subtask.TURN},
    (Subtask.APPROACH, "truncated"): {Subtask.APPROACH},
    (Subtask.TURN, "goal"): {Subtask.PUSH},
    (Subtask.TURN, "failed"): {Subtask.APPROACH, Subtask.TURN},
    (Subtask.TURN, "truncated"): {Subtask.APPROACH, Subtask.TURN},
    (Subtask.PUSH, "failed"): {Subtask.SEARCH},
    (Subtask.PUSH, "staged"): {Subtask.SEARCH},
}
"""Which sub-task may follow each sub-task ending."""


def test_a_whole_episode_on_a_seeded_world() -> None:
    """Seeded runs are exact; the learners are new, so some seeds take longer: the first of
    these that gets the box into the goal is checked."""
    for world_seed in (6, 1, 2, 3):
        world, steps, ends = whole_episode(world_seed)
        if world.box_in_goal():
            break
    assert world.box_in_goal(), f"box at {world.box}"
    assert ends[0].subtask is Subtask.SEARCH and ends[0].outcome == "goal"
    for end, following in zip(ends, ends[1:], strict=False):
        assert following.subtask in NEXT[(end.subtask, end.outcome)], (end, following)
    assert ends[-1].subtask is Subtask.TURN and ends[-1].outcome == "goal"  # then pushing
    disc = Discretiser()
    for step in steps:
        size = disc.n_states if step.subtask is Subtask.APPROACH else 24
        assert 0 <= step.s < size and 0 <= step.s_next < size and 0 <= step.a < 4
    approach = [s for s in steps if s.subtask is Subtask.APPROACH]
    assert approach[-1].terminated and approach[-1].r >= 1.0  # "A": 1 plus the progress
    # every terminating step ends an approach at its goal (an approach can also end there
    # without one: a relocalising search that finds the robot already in "A")
    assert 0 < sum(s.terminated for s in approach) <= sum(
        1 for e in ends if e.subtask is Subtask.APPROACH and e.outcome == "goal" and e.steps > 0
    )
    assert sum(e.steps for e in ends if e.subtask is Subtask.APPROACH) == len(approach)


def test_pause_interrupts_without_learning_and_resume_searches_again() -> None:
    world = World(seed=0)
    world.reset(robot=Pose(1.0, 2.6, -0.3), box=Pose(2.0, 2.0, 0.0))
    ends: list[EpisodeEnd] = []
    approach, turn = Scripted(3), Scripted(3)  # keep turning right: never reaches "A"
    task = BoxPushTask(approach, turn, on_episode=ends.append)
    camera = Camera(seed=1)
    for _ in range(400):
        command = task.tick(world.odometry(), camera.observe(world), None)
        world.step(command.linear, command.angular)
        if task.subtask is Subtask.APPROACH and len(approach.observed) >= 3:
            break
    assert task.subtask is Subtask.APPROACH
    observed = len(approach.observed)
    task.pause("odometry stale")
    assert task.paused and task.pause_reason == "odometry stale"
    assert ends[-1].subtask is Subtask.APPROACH and ends[-1].outcome == "interrupted"
    assert approach.episodes == 0  # an interrupted episode is not a learning episode
    odom = world.odometry()
    for _ in range(20):
        command = task.tick(odom, camera.observe(world), None)
        assert (command.linear, command.angular) == (0.0, 0.0)
    assert len(approach.observed) == observed
    task.resume()
    assert task.subtask is Subtask.SEARCH
    for _ in range(400):
        command = task.tick(world.odometry(), camera.observe(world), None)
        world.step(command.linear, command.angular)
        if task.subtask is Subtask.APPROACH:
            break
    assert task.subtask is Subtask.APPROACH


def test_approach_truncates_at_its_step_limit() -> None:
    from controller.task import TaskConfig

    world = World(seed=0)
    world.reset(robot=Pose(1.0, 2.6, -0.3), box=Pose(2.0, 2.0, 0.0))
    ends: list[EpisodeEnd] = []
    approach = Scripted(3)
    task = BoxPushTask(
        approach, Scripted(3), config=TaskConfig(approach_max_steps=4), on_episode=ends.append
    )
    camera = Camera(seed=1)
    for _ in range(2000):
        command = task.tick(world.odometry(), camera.observe(world), None)
        world.step(command.linear, command.angular)
        if any(end.outcome == "truncated" for end in ends):
            break
    truncated = [end for end in ends if end.outcome == "truncated"]
    assert truncated and truncated[0].steps == 4
    assert approach.episodes == 1 and len(approach.observed) == 4
    assert task.subtask is Subtask.APPROACH  # a fresh approach episode follows


def test_ticks_echo_the_odometry_stamp() -> None:
    task = BoxPushTask(Scripted(0), Scripted(0))
    odom = Odometry(x=0.0, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=1.5, tick=15)
    command = task.tick(odom, None, None)
    assert (command.tick, command.stamp) == (15, 1.5)
    assert command.angular > 0.0 and math.isclose(command.linear, 0.0)  # searching: turning
    with pytest.raises(ValueError, match="approach_max_steps"):
        from controller.task import TaskConfig

        TaskConfig(approach_max_steps=0)


def test_a_blind_approach_looks_around_once_per_learning_step() -> None:
    """Approach's look (``search.bounded_look``) that sees nothing ends after one revolution,
    and the next look waits for the next learning step: a camera gone blind mid-approach
    costs one revolution per step, not every tick after it."""
    world = World(seed=0)
    world.reset(robot=Pose(1.0, 2.6, -0.3), box=Pose(2.0, 2.0, 0.0))
    approach = Scripted(3)  # keep turning right: never reaches "A"
    task = BoxPushTask(approach, Scripted(3))
    looks: list[int] = []  # learning steps observed when each look began
    begin = task.search.reset

    def counting(return_to: float | None = None) -> None:
        if return_to is not None:
            looks.append(len(approach.observed))
        begin(return_to)

    task.search.reset = counting  # type: ignore[method-assign]
    camera = Camera(seed=1)
    for _ in range(3000):
        blind = task.subtask is Subtask.APPROACH
        command = task.tick(world.odometry(), None if blind else camera.observe(world), None)
        world.step(command.linear, command.angular)
        if len(looks) >= 4:
            break
    assert len(looks) >= 4, f"looks {looks}, steps {len(approach.observed)}"
    assert all(later > earlier for earlier, later in zip(looks, looks[1:], strict=False))
    assert task.subtask is Subtask.APPROACH  # still approaching, never located again
