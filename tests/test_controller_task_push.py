"""PushRule: push along the box-goal line, then back away and look before calling it done."""

from __future__ import annotations

import math

import pytest

from controller.task.frame import wrap_angle
from controller.task.perception import Perception
from controller.task.primitives import PrimitiveExecutor, SonarGuard
from controller.task.rules import PushConfig, PushOutcome, PushRule, SearchConfig, SearchRule
from interfaces.messages import CmdVel, Odometry, SonarScan
from sim.sensors import SonarRing

CONFIG = PushConfig()
RING = SonarRing().geometry


def odom_at(x: float, stamp: float) -> Odometry:
    """The robot on the x axis facing +x (towards box and goal)."""
    return Odometry(x=x, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=stamp)


def scene(goal_x: float) -> Perception:
    """Box estimated at (1, 0) and goal at (goal_x, 0), both last seen at t = 0."""
    perception = Perception()
    perception.seed("box", 1.0, 0.0, 0.02, 0.0)
    perception.seed("goal", goal_x, 0.0, 0.02, 0.0)
    return perception


def start_check(
    perception: Perception, executor: PrimitiveExecutor | None = None
) -> tuple[PushRule, CmdVel]:
    """A push whose estimates already put the box in the goal: its first command."""
    push = PushRule(executor or PrimitiveExecutor(), CONFIG)
    return push, push.update(odom_at(0.6, 1.0), perception)


def scan(behind: float) -> SonarScan:
    """Every sonar reads 3 m but those looking backwards, which read ``behind`` (m)."""
    ranges = [behind if abs(abs(wrap_angle(a)) - math.pi) < 0.4 else 3.0 for a in RING.angles]
    n = len(ranges)
    return SonarScan(ranges=ranges, ages=[0.0] * n, valid=[True] * n, max_range=5.0, stamp=1.0)


def test_a_push_short_of_the_goal_drives_into_the_box() -> None:
    push = PushRule(PrimitiveExecutor(), CONFIG)
    command = push.update(odom_at(0.6, 1.0), scene(goal_x=2.0))
    assert push.outcome is PushOutcome.RUNNING
    assert command.linear > 0.0


def test_reaching_the_estimated_goal_backs_away_instead_of_declaring_success() -> None:
    push, command = start_check(scene(goal_x=1.05))
    assert push.outcome is PushOutcome.RUNNING
    assert command.linear < 0.0
    assert command.angular == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("seen_at", "outcome", "reason"),
    [
        (1.12, PushOutcome.SUCCESS, "box in goal (goal seen again)"),
        (1.5, PushOutcome.FAILED, "box 0.50 m from the goal seen again"),
    ],
)
def test_the_goal_seen_again_decides(seen_at: float, outcome: PushOutcome, reason: str) -> None:
    perception = scene(goal_x=1.05)
    push, _ = start_check(perception)
    perception.seed("goal", seen_at, 0.0, 0.02, 1.05)  # a sighting while backing away
    command = push.update(odom_at(0.58, 1.1), perception)
    assert (push.outcome, push.reason) == (outcome, reason)
    assert (command.linear, command.angular) == (0.0, 0.0)


def follow(push: PushRule, perception: Perception, odom: Odometry, seconds: float) -> Odometry:
    """Run ``push`` on a robot that moves exactly as commanded (0.1 s ticks) until the push
    ends; the last odometry. Fails if it runs longer than ``seconds``."""
    dt = 0.1
    while push.outcome is PushOutcome.RUNNING:
        command = push.update(odom, perception)
        assert odom.stamp < seconds, "the check never ended"
        theta = odom.theta + command.angular * dt
        odom = Odometry(
            x=odom.x + command.linear * dt * math.cos(theta),
            y=odom.y + command.linear * dt * math.sin(theta),
            theta=wrap_angle(theta),
            linear=command.linear,
            angular=command.angular,
            stamp=odom.stamp + dt,
        )
    assert (command.linear, command.angular) == (0.0, 0.0)
    return odom


def test_a_push_begun_out_of_line_lines_up_behind_the_box_first() -> None:
    perception = scene(goal_x=2.0)  # box (1, 0), goal (2, 0): the line is the x axis
    push = PushRule(PrimitiveExecutor(), CONFIG)
    odom = Odometry(x=0.6, y=0.35, theta=0.0, linear=0.0, angular=0.0, stamp=1.0)
    path = []
    for _ in range(300):  # 30 s of a robot that moves exactly as commanded
        command = push.update(odom, perception)
        path.append((odom, command))
        if abs(odom.y) < 0.03 and command.linear > 0.0 and abs(odom.theta) < math.radians(5):
            break  # on the line, facing the box, driving into it
        theta = odom.theta + command.angular * 0.1
        odom = Odometry(
            x=odom.x + command.linear * 0.1 * math.cos(theta),
            y=odom.y + command.linear * 0.1 * math.sin(theta),
            theta=wrap_angle(theta),
            linear=command.linear,
            angular=command.angular,
            stamp=odom.stamp + 0.1,
        )
    assert push.outcome is PushOutcome.RUNNING
    assert abs(odom.y) < 0.03 and odom.x == pytest.approx(1.0 - CONFIG.line_up_distance, abs=0.05)
    assert max(o.x for o, _ in path) < 1.0 - 0.3  # never drove into the box on the way


def test_a_check_that_cannot_see_the_goal_backs_away_then_steps_aside() -> None:
    perception = scene(goal_x=1.05)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    end = follow(push, perception, odom_at(0.6, 1.0), seconds=40.0)
    assert push.outcome is PushOutcome.FAILED
    assert push.reason == "goal still hidden (backed away, stepped aside)"
    # beside the line of sight, behind the box (1, 0)
    assert end.x == pytest.approx(1.0 - CONFIG.sidestep_behind, abs=0.05)
    assert abs(end.y) == pytest.approx(CONFIG.sidestep, abs=0.05)
    to_goal = math.atan2(0.0 - end.y, 1.05 - end.x)
    assert abs(wrap_angle(end.theta - to_goal)) < math.radians(3.0)  # facing the goal


def test_without_the_sidestep_the_check_fails_once_backed_away() -> None:
    perception = scene(goal_x=1.05)
    push = PushRule(PrimitiveExecutor(), PushConfig(sidestep=0.0))
    end = follow(push, perception, odom_at(0.6, 1.0), seconds=6.0)
    assert (push.outcome, push.reason) == (PushOutcome.FAILED, "goal still hidden (backed away)")
    assert 0.6 - end.x == pytest.approx(CONFIG.check_distance, abs=0.03) and end.y == 0.0


def test_the_sidestep_goes_to_the_side_the_robot_is_on() -> None:
    perception = scene(goal_x=1.05)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    start = Odometry(x=0.6, y=-0.05, theta=0.0, linear=0.0, angular=0.0, stamp=1.0)
    end = follow(push, perception, start, seconds=40.0)
    assert end.y < -CONFIG.sidestep + 0.05  # right of the box-goal line, as it started


def test_a_long_push_stops_part_way_and_its_sighting_stages_it() -> None:
    perception = scene(goal_x=3.0)  # 2 m from the box: beyond stage_beyond
    push = PushRule(PrimitiveExecutor(), CONFIG)
    box_to_goal = 3.0 - 1.0
    steps = int((box_to_goal - CONFIG.stage_distance) / 0.02) + 2
    drive(push, perception, [0.6 + 0.02 * i for i in range(steps)])
    assert push.stopped == "stage" and push.outcome is PushOutcome.RUNNING
    stamp = 1.0 + 0.1 * steps
    perception.seed("goal", 3.0, 0.0, 0.02, stamp)  # the goal seen again while checking
    box = perception.box
    assert box is not None
    push.update(odom_at(box.x - 0.45, stamp + 0.1), perception)
    assert push.outcome is PushOutcome.STAGED
    assert push.reason == f"box {3.0 - box.x:.2f} m from the goal seen again"


def test_a_push_begun_near_the_goal_is_not_staged() -> None:
    perception = scene(goal_x=1.0 + CONFIG.stage_beyond - 0.05)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    drive(push, perception, [0.6 + 0.02 * i for i in range(60)])
    assert push.stopped != "stage"


def test_the_sonar_guard_stops_the_check_when_something_is_behind() -> None:
    executor = PrimitiveExecutor(guard=SonarGuard(RING))
    perception = scene(goal_x=1.05)
    push = PushRule(executor, PushConfig(sidestep=0.0))
    push.update(odom_at(0.6, 1.0), perception)
    clear = push.update(odom_at(0.59, 1.1), perception, scan(behind=3.0))
    assert push.outcome is PushOutcome.RUNNING and clear.linear < 0.0
    command = push.update(odom_at(0.58, 1.2), perception, scan(behind=0.05))
    assert (push.outcome, push.reason) == (PushOutcome.FAILED, "goal still hidden (stopped short)")
    assert (command.linear, command.angular) == (0.0, 0.0)
    assert executor.done


def test_a_push_ending_during_its_check_stops_the_backward_drive() -> None:
    executor = PrimitiveExecutor()
    perception = scene(goal_x=1.05)
    push, _ = start_check(perception, executor)
    assert not executor.done
    push.update(odom_at(0.6, 1.0 + CONFIG.time_limit), perception)  # the push's time is up
    assert (push.outcome, push.reason) == (PushOutcome.FAILED, "time limit")
    assert executor.done  # the search that follows does not inherit the drive


def test_reset_forgets_a_check_in_progress() -> None:
    perception = scene(goal_x=1.05)
    push, _ = start_check(perception)
    push.reset()
    perception.seed("goal", 2.0, 0.0, 0.02, 2.0)  # the goal now far beyond the box
    command = push.update(odom_at(0.6, 3.0), perception)
    assert push.outcome is PushOutcome.RUNNING
    assert command.linear > 0.0  # pushing again, not backing away


def drive(push: PushRule, perception: Perception, xs: list[float], t0: float = 1.0) -> None:
    """Push ticks 0.1 s apart with the robot at each x, the box estimate kept 0.4 m ahead."""
    for i, x in enumerate(xs):
        stamp = t0 + 0.1 * i
        perception.seed("box", x + 0.4, 0.0, 0.02, stamp)
        push.update(odom_at(x, stamp), perception)
        if push.stopped:
            return


def test_a_box_passing_the_goal_stops_the_push_and_checks() -> None:
    perception = scene(goal_x=1.5)
    perception.seed("goal", 1.5, 0.2, 0.02, 0.0)  # the box passes 0.2 m beside the goal
    push = PushRule(PrimitiveExecutor(), CONFIG)
    drive(push, perception, [0.6 + 0.02 * i for i in range(40)])
    assert push.stopped == "overshoot" and push.outcome is PushOutcome.RUNNING
    assert push.executor.primitive is not None and not push.executor.done  # backing away


def test_growth_far_from_the_goal_is_noise_not_overshoot() -> None:
    perception = scene(goal_x=3.0)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    push.update(odom_at(0.6, 1.0), perception)
    perception.seed("box", 0.8, 0.0, 0.02, 1.1)  # the box estimate jumps back 0.2 m
    command = push.update(odom_at(0.6, 1.1), perception)
    assert push.stopped == "" and command.linear > 0.0


def test_the_paper_push_drives_past_the_goal() -> None:
    paper = PushConfig(
        stop_on_overshoot=False,
        stop_on_stall=False,
        limit_to_expected=False,
        require_fresh_goal=False,
        goal_tolerance=0.01,
    )
    push = PushRule(PrimitiveExecutor(), paper)
    perception = scene(goal_x=1.5)
    perception.seed("goal", 1.5, 0.2, 0.02, 0.0)
    drive(push, perception, [0.6 + 0.02 * i for i in range(40)])
    assert push.stopped == "" and push.outcome is PushOutcome.RUNNING


def test_a_push_that_takes_longer_than_expected_checks() -> None:
    perception = scene(goal_x=2.0)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    push.update(odom_at(0.6, 1.0), perception)
    expected = (2.0 - 0.6) / CONFIG.speed
    limit = CONFIG.expected_time_factor * expected + CONFIG.expected_time_slack
    push.update(odom_at(0.6, 1.0 + limit - 0.1), perception)
    assert push.stopped == ""
    push.update(odom_at(0.6, 1.0 + limit), perception)
    assert push.stopped == "longer than expected"


def test_a_stalled_robot_stops_pushing_and_checks() -> None:
    perception = scene(goal_x=2.0)
    perception.odometry.stalled = True  # as the sonars would say (test_controller_task_odometry)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    command = push.update(odom_at(0.6, 1.0), perception)
    assert push.stopped == "stalled" and command.linear <= 0.0


def test_no_push_towards_a_stale_goal() -> None:
    perception = Perception()
    perception.seed("box", 1.0, 0.0, 0.02, 0.0)
    perception.seed("goal", 2.0, 0.0, 0.8, 0.0)  # known to 0.8 m only
    push = PushRule(PrimitiveExecutor(), PushConfig(sight_first=False))
    command = push.update(odom_at(0.6, 1.0), perception)
    assert push.outcome is PushOutcome.FAILED and push.reason.startswith("goal estimate too stale")
    assert (command.linear, command.angular) == (0.0, 0.0)


def test_a_stale_goal_is_sighted_first_and_refused_if_it_stays_hidden() -> None:
    perception = Perception()
    perception.seed("box", 1.0, 0.0, 0.02, 0.0)
    perception.seed("goal", 2.0, 0.0, 0.8, 0.0)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    first = push.update(odom_at(0.6, 1.0), perception)
    assert push.outcome is PushOutcome.RUNNING and first.angular > 0.0  # turns to step aside
    end = follow(push, perception, odom_at(0.6, 1.0), seconds=40.0)
    assert push.outcome is PushOutcome.FAILED and push.reason.startswith("goal estimate too stale")
    assert abs(end.y) == pytest.approx(CONFIG.sidestep, abs=0.05)  # it looked from the side
    assert end.x == pytest.approx(1.0 - CONFIG.sidestep_behind, abs=0.05)


def test_a_sighting_of_a_stale_goal_lets_the_push_go_on() -> None:
    perception = Perception()
    perception.seed("box", 1.0, 0.0, 0.02, 0.0)
    perception.seed("goal", 2.0, 0.0, 0.5, 0.0)  # stale, but not refused outright
    push = PushRule(PrimitiveExecutor(), CONFIG)
    push.update(odom_at(0.6, 1.0), perception)
    perception.seed("goal", 2.1, 0.0, 0.05, 1.1)  # seen as it turns to step aside
    command = push.update(odom_at(0.6, 1.2), perception)
    assert push.outcome is PushOutcome.RUNNING and command.linear > 0.0  # pushing at once


TICK = 0.1
"""Control period (s) of the searches below."""


def step_search(
    search: SearchRule, perception: Perception, ticks: int, theta: float = 0.0
) -> list[tuple[float, CmdVel]]:
    """Run ``search`` from the origin on an ideal base for up to ``ticks`` ticks, until it is
    done: per tick the heading (rad, unwrapped) it began at and the command it gave."""
    x = y = 0.0
    trace = []
    for tick in range(ticks):
        odom = Odometry(
            x=x,
            y=y,
            theta=wrap_angle(theta),
            linear=0.0,
            angular=0.0,
            stamp=TICK * tick,
            tick=tick,
        )
        command = search.update(odom, perception)
        trace.append((theta, command))
        if search.done:
            break
        x += command.linear * TICK * math.cos(theta)
        y += command.linear * TICK * math.sin(theta)
        theta += command.angular * TICK
    return trace


@pytest.mark.parametrize("bounded", [True, False])
def test_a_look_around_ends_after_one_revolution_even_unlocated(bounded: bool) -> None:
    """Approach's look (a search asked to return to its heading) that never locates the
    objects turns once round and back, and ends (``bounded_look``); unbounded it searches on,
    driving forward after the revolution as the first search does."""
    config = SearchConfig(bounded_look=bounded)
    search = SearchRule(PrimitiveExecutor(), config)
    perception = Perception()  # never sees anything: never located
    search.reset(return_to=0.0)
    trace = step_search(search, perception, 400)
    commands = [command for _, command in trace]
    theta, dt = trace[-1][0], TICK
    revolution_ticks = config.revolution / config.turn_rate / dt
    if bounded:
        assert search.done and revolution_ticks < len(commands) < 2 * revolution_ticks
        assert all(c.linear == 0.0 for c in commands)  # it turned in place, never drove
        assert abs(wrap_angle(theta)) < math.radians(3.0)  # facing as before
    else:
        assert not search.done and any(c.linear > 0.0 for c in commands)


def drive_search(perception: Perception, ticks: int, theta: float = 0.0) -> list[float]:
    """Run a full search (no heading to return to) that never locates; the headings (rad)
    at which it drove its forward steps."""
    search = SearchRule(PrimitiveExecutor(), SearchConfig())
    search.reset()
    trace = step_search(search, perception, ticks, theta)
    assert not search.done
    return [
        wrap_angle(heading)
        for (_, before), (heading, command) in zip(trace, trace[1:], strict=False)
        if command.linear > 0.0 and not before.linear > 0.0
    ]


def test_a_search_steps_towards_a_far_box_it_has_not_located() -> None:
    perception = Perception()
    perception.seed("box", 0.0, -3.0, 0.5, 0.0)  # known too roughly to count as located
    steps = drive_search(perception, 200, theta=1.0)
    assert steps and steps[0] == pytest.approx(-math.pi / 2, abs=math.radians(3.0))


def test_a_search_beside_the_box_steps_round_it() -> None:
    """Near the box, a goal it hides comes into view only from another side."""
    perception = Perception()
    perception.seed("box", 0.6, 0.0, 0.05, 0.0)  # just ahead; no goal seen
    steps = drive_search(perception, 200)
    assert steps and steps[0] == pytest.approx(math.pi / 2, abs=math.radians(3.0))


def test_a_search_that_finds_nothing_steps_a_new_way_each_revolution() -> None:
    """A full revolution returns to the heading it began with; stepping on along it drove
    the robot into the same wall again and again."""
    steps = drive_search(Perception(), 500)
    assert len(steps) >= 3
    for a, b in zip(steps, steps[1:], strict=False):
        assert abs(wrap_angle(b - a)) > 1.0  # about the golden angle, 2.4 rad, apart


def run_look(config: SearchConfig, perception: Perception, ticks: int = 400) -> list[float]:
    """Approach's look from heading 0 at the origin; the heading (rad, unwrapped) per tick
    until it is done."""
    search = SearchRule(PrimitiveExecutor(), config)
    search.reset(return_to=0.0)
    trace = step_search(search, perception, ticks)
    assert search.done, "the look never ended"
    assert all(command.linear == 0.0 for _, command in trace)  # a look never drives
    return [heading for heading, _ in trace]


def test_a_look_glances_at_the_uncertain_estimate_and_turns_back() -> None:
    perception = Perception()
    perception.seed("box", 0.0, 1.0, 0.3, 0.0)  # to the left, uncertain
    perception.seed("goal", 2.0, 0.0, 0.05, 0.0)  # ahead, located
    glance = run_look(SearchConfig(), perception)
    assert max(glance) == pytest.approx(math.pi / 2, abs=math.radians(5.0))  # faced the box
    assert abs(glance[-1]) < math.radians(3.0)  # and back to the heading it had
    sweep = run_look(SearchConfig(glance=False), perception)
    assert max(sweep) > 2.0 * math.pi - 0.1  # the paper's look turns right round
    assert len(glance) < 0.6 * len(sweep)  # a quarter turn there and back, and the dwell


def test_a_push_from_the_goal_side_of_the_box_is_refused() -> None:
    """Lining up from past the box would drive through it, pushing it away from the goal."""
    perception = Perception()
    perception.seed("box", 1.0, 0.0, 0.02, 0.0)
    perception.seed("goal", 2.5, 0.0, 0.05, 0.0)
    push = PushRule(PrimitiveExecutor(), CONFIG)
    past = Odometry(x=1.5, y=0.0, theta=math.pi, linear=0.0, angular=0.0, stamp=1.0)
    command = push.update(past, perception)
    assert push.outcome is PushOutcome.FAILED and push.refused
    assert "not behind the box" in push.reason and command.linear == 0.0
    behind = PushRule(PrimitiveExecutor(), CONFIG)  # from behind, the same push goes ahead
    behind.update(odom_at(0.6, 1.0), perception)
    assert behind.outcome is PushOutcome.RUNNING and not behind.refused
