"""The world's kinematics, noise, collisions and box pushing (sim.world)."""

from __future__ import annotations

import math
import statistics

import pytest

from sim.geometry import Square, disc_square_contact, wrap_angle
from sim.world import SCENARIOS, Pose, World, WorldConfig, without_noise

BOX = Pose(2.0, 2.0, 0.0)
BEHIND_BOX = Pose(1.4, 2.0, 0.0)
"""The robot 0.6 m behind the default box, facing it and the goal."""


def drive(world: World, linear: float, angular: float, ticks: int) -> None:
    for _ in range(ticks):
        world.step(linear, angular)


def trajectory(seed: int, ticks: int = 60) -> list[tuple[float, float, float]]:
    world = World(seed=seed)
    scenario = SCENARIOS["a"]
    world.reset(robot=scenario.robot, box=scenario.box)
    poses = []
    for i in range(ticks):
        world.step(0.3, 0.6 if i % 20 < 10 else -0.4)
        poses.append((world.robot.x, world.robot.y, world.robot.theta))
    return poses


def test_same_seed_same_trajectory_different_seed_differs() -> None:
    assert trajectory(7) == trajectory(7)
    assert trajectory(7) != trajectory(8)


def test_reset_seed_restarts_the_noise() -> None:
    world = World(seed=1)
    runs = []
    for _ in range(2):
        world.reset(robot=BEHIND_BOX, box=BOX, seed=5)
        drive(world, 0.2, 0.3, 30)
        runs.append((world.robot, world.box, world.odometry()))
    assert runs[0] == runs[1]


def test_time_and_tick_advance_by_dt() -> None:
    world = World(seed=0)
    world.reset(robot=BEHIND_BOX, box=BOX)
    drive(world, 0.0, 0.0, 25)
    assert world.tick == 25
    assert world.time == pytest.approx(2.5)
    odometry = world.odometry()
    assert (odometry.tick, odometry.stamp) == (25, pytest.approx(2.5))


def test_standing_still_stays_put() -> None:
    world = World(seed=0)
    world.reset(robot=Pose(1.0, 1.0, 0.5), box=BOX)
    drive(world, 0.0, 0.0, 50)
    assert world.robot == Pose(1.0, 1.0, 0.5)


def test_odometry_starts_at_truth_then_drifts_but_stays_close() -> None:
    world = World(seed=3)
    world.reset(robot=Pose(1.0, 3.0, 0.0), box=BOX)
    start = world.odometry()
    assert (start.x, start.y, start.theta) == (1.0, 3.0, 0.0)
    for i in range(40):  # about 1 m of driving with turns, no contact
        world.step(0.25, 0.4 if i < 20 else -0.4)
    odometry, truth = world.odometry(), world.robot
    position_error = math.hypot(odometry.x - truth.x, odometry.y - truth.y)
    heading_error = abs(wrap_angle(odometry.theta - truth.theta))
    assert position_error > 1e-3 or heading_error > 1e-3
    assert position_error < 0.15
    assert heading_error < math.radians(15)
    assert (odometry.linear, odometry.angular) == (0.25, -0.4)


def test_odometry_is_exact_without_noise() -> None:
    world = World(without_noise(), seed=0)
    world.reset(robot=Pose(1.0, 3.0, 0.0), box=BOX)
    drive(world, 0.25, 0.4, 20)
    odometry, truth = world.odometry(), world.robot
    assert (odometry.x, odometry.y, odometry.theta) == pytest.approx(
        (truth.x, truth.y, truth.theta)
    )


def test_speeds_saturate_at_the_config_limits() -> None:
    world = World(without_noise(), seed=0)
    world.reset(robot=Pose(1.0, 3.0, 0.0), box=BOX)
    world.step(10.0, 0.0)
    assert world.robot.x == pytest.approx(1.0 + world.config.max_linear * world.config.dt)
    assert world.odometry().linear == world.config.max_linear


@pytest.mark.parametrize("theta", [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.3])
def test_walls_stop_the_robot(theta: float) -> None:
    world = World(seed=2)
    world.reset(robot=Pose(3.5, 3.0, theta), box=BOX)
    cfg = world.config
    r = cfg.robot_radius
    for _ in range(200):
        world.step(cfg.max_linear, 0.0)
        x, y = world.robot.x, world.robot.y
        assert r - 1e-9 <= x <= cfg.room_width - r + 1e-9
        assert r - 1e-9 <= y <= cfg.room_height - r + 1e-9
    against_a_wall = min(x - r, cfg.room_width - r - x, y - r, cfg.room_height - r - y)
    assert against_a_wall == pytest.approx(0.0, abs=1e-9)


def test_pushing_the_box_centrally_moves_it_straight() -> None:
    world = World(without_noise(), seed=0)
    world.reset(robot=BEHIND_BOX, box=BOX)
    drive(world, 0.2, 0.0, 30)  # 0.6 m: 0.33 m to contact, then pushing
    box = world.box
    assert box.x > 2.2
    assert box.y == pytest.approx(2.0, abs=1e-9)
    assert box.theta == pytest.approx(0.0, abs=1e-9)
    assert world.robot.x == pytest.approx(box.x - 0.15 - 0.18, abs=0.01)


@pytest.mark.parametrize("offset, turn_sign", [(-0.1, 1.0), (0.1, -1.0)])
def test_an_off_centre_push_rotates_the_box(offset: float, turn_sign: float) -> None:
    # Pushing right of the centre (robot below the box's axis) turns the box counter-clockwise.
    world = World(without_noise(), seed=0)
    world.reset(robot=Pose(1.4, 2.0 + offset, 0.0), box=BOX)
    drive(world, 0.2, 0.0, 25)
    assert world.box.x > 2.05
    assert turn_sign * world.box.theta > math.radians(5)


def test_the_box_stops_at_a_wall_and_the_robot_behind_it() -> None:
    world = World(seed=4)
    world.reset(robot=Pose(3.9, 2.0, 0.0), box=Pose(4.5, 2.0, 0.0))
    cfg = world.config
    for _ in range(100):
        world.step(0.3, 0.0)
        corners = world.box_square.corners()
        assert all(-1e-9 <= x <= cfg.room_width + 1e-9 for x, _ in corners)
        contact = disc_square_contact(
            world.robot.x, world.robot.y, cfg.robot_radius, world.box_square
        )
        assert contact is None or contact.depth < 1e-6
    assert max(x for x, _ in world.box_square.corners()) == pytest.approx(cfg.room_width)


def test_a_fast_robot_does_not_tunnel_through_the_box() -> None:
    world = World(seed=0)
    world.reset(robot=Pose(1.6, 2.0, 0.0), box=BOX)
    for _ in range(20):
        world.step(100.0, 0.0)  # saturates at max_linear
        assert world.robot.x < world.box.x
    assert world.box.x > 2.5


def test_box_reaches_the_goal_when_pushed_straight() -> None:
    world = World(without_noise(), seed=0)
    world.reset(robot=BEHIND_BOX, box=BOX)
    ticks = 0
    while not world.box_in_goal() and ticks < 200:
        world.step(0.2, 0.0)
        ticks += 1
    assert world.box_in_goal()
    assert math.hypot(world.box.x - 4.0, world.box.y - 2.0) <= world.config.goal_radius


@pytest.mark.parametrize("seed", range(5))
def test_box_reaches_the_goal_with_noise_when_the_pusher_aims_at_it(seed: int) -> None:
    # With slip, bias and friction noise an open-loop push drifts off; steering at the box
    # (what the push rule does) keeps it going: the world is pushable, not adversarial.
    world = World(seed=seed)
    world.reset(robot=BEHIND_BOX, box=BOX)
    for _ in range(300):
        robot, box = world.robot, world.box
        aim = math.atan2(box.y - robot.y, box.x - robot.x)
        world.step(0.15, 2.0 * wrap_angle(aim - robot.theta))
        if world.box_in_goal():
            break
    assert world.box_in_goal()


def test_turn_asymmetry_is_visible_statistically() -> None:
    """Commanded +30 deg turns come out ~5% larger, -25 deg ones as commanded (defaults)."""
    ticks = 10
    executed: dict[float, list[float]] = {30.0: [], -25.0: []}
    for command in executed:
        rate = math.radians(command) / (ticks * WorldConfig().dt)
        for seed in range(40):
            world = World(seed=seed)
            world.reset(robot=Pose(4.0, 3.5, 0.0), box=BOX)  # away from the uneven floor
            drive(world, 0.0, rate, ticks)
            executed[command].append(math.degrees(world.robot.theta))
            assert math.degrees(world.odometry().theta) == pytest.approx(command)
    ccw = statistics.fmean(executed[30.0]) / 30.0
    cw = statistics.fmean(executed[-25.0]) / -25.0
    assert ccw == pytest.approx(1.05, abs=0.015)
    assert cw == pytest.approx(1.0, abs=0.015)
    assert statistics.stdev(executed[30.0]) > 0.1  # and noisy


def test_forward_moves_fall_short_and_curve_left() -> None:
    distances, headings = [], []
    for seed in range(30):
        world = World(seed=seed)
        world.reset(robot=Pose(3.5, 3.4, 0.0), box=BOX)  # clear of the uneven floor
        drive(world, 0.3, 0.0, 10)
        distances.append(world.robot.x - 3.5)
        headings.append(world.robot.theta)
    assert statistics.fmean(distances) == pytest.approx(0.97 * 0.3, abs=0.005)
    assert statistics.fmean(headings) == pytest.approx(0.05 * 0.97 * 0.3, abs=0.004)


def test_uneven_floor_spreads_the_outcome() -> None:
    def heading_spread(start: Pose) -> float:
        headings = []
        for seed in range(30):
            world = World(seed=seed)
            world.reset(robot=start, box=BOX)
            drive(world, 0.2, 0.0, 5)
            headings.append(world.robot.theta)
        return statistics.stdev(headings)

    patch = WorldConfig().floor_patches[0]
    on_patch = Pose(patch.x_min + 0.2, 0.5 * (patch.y_min + patch.y_max), 0.0)
    assert heading_spread(on_patch) > 3.0 * heading_spread(Pose(3.5, 3.4, 0.0))


def test_box_in_goal_uses_the_goal_radius() -> None:
    world = World(seed=0)
    world.reset(robot=BEHIND_BOX, box=Pose(4.25, 2.1, 0.0))
    assert world.box_in_goal()
    world.reset(robot=BEHIND_BOX, box=Pose(4.25, 2.2, 0.0))
    assert not world.box_in_goal()
    world.reset(robot=BEHIND_BOX, box=Pose(4.25, 2.2, 0.0), goal=(4.3, 2.2))
    assert world.goal == (4.3, 2.2)
    assert world.box_in_goal()


@pytest.mark.parametrize("name", ["a", "b"])
def test_scenarios_are_valid_starts(name: str) -> None:
    scenario = SCENARIOS[name]
    world = World(seed=0)
    world.reset(robot=scenario.robot, box=scenario.box, goal=scenario.goal)
    assert not world.box_in_goal()
    clearance = math.hypot(scenario.robot.x - scenario.box.x, scenario.robot.y - scenario.box.y)
    assert clearance > 0.65  # outside ring 0: the approach has work to do


def test_scenario_a_has_the_robot_between_box_and_goal() -> None:
    a = SCENARIOS["a"]
    assert a.box.x < a.robot.x < a.goal[0]
    assert a.robot.y != a.box.y


def test_contact_helper_matches_the_square() -> None:
    square = Square.at(0.0, 0.0, 0.0, 0.3)
    assert disc_square_contact(0.4, 0.0, 0.18, square) is None
    contact = disc_square_contact(0.3, 0.0, 0.18, square)
    assert contact is not None
    assert (contact.depth, contact.nx, contact.ny) == pytest.approx((0.03, 1.0, 0.0))
