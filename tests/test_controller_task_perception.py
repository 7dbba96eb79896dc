"""Perception: Kalman filters of box and goal in the odometry frame, from camera blobs."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from bench.optimal import make_env
from controller.learning import train
from controller.task import make_approach_agent, make_turn_agent
from controller.task.perception import Estimate, Perception, PerceptionConfig
from controller.task.primitives import PrimitiveExecutor
from controller.task.rules import SearchConfig, SearchRule
from interfaces.messages import Blob, BlobList, Odometry
from sim.sensors import Camera, CameraConfig
from sim.world import ActuatorBias, Pose, WheelSlip, World, WorldConfig

QUIET = WorldConfig(
    actuator=ActuatorBias(1.0, 1.0, 1.0, 1.0, 0.0), slip=WheelSlip(0.0, 0.0, 0.0), floor_patches=()
)


def odom_at(x: float, y: float, theta: float, stamp: float) -> Odometry:
    return Odometry(x=x, y=y, theta=theta, linear=0.0, angular=0.0, stamp=stamp)


def test_estimates_converge_to_the_true_positions_when_seen() -> None:
    world = World(QUIET, seed=0)
    # robot behind-left of the box, looking between box and goal: both in view
    world.reset(robot=Pose(1.0, 2.6, -0.3), box=Pose(2.0, 2.0, 0.0))
    camera = Camera(CameraConfig(miss_prob=0.0), seed=1)
    perception = Perception()
    assert perception.box is None and not perception.located()
    for _ in range(30):
        perception.update(world.odometry(), camera.observe(world))
        world.step(0.0, 0.0)
    box, goal = perception.box, perception.goal
    assert box is not None and goal is not None
    assert math.hypot(box.x - 2.0, box.y - 2.0) < 0.12
    assert math.hypot(goal.x - 4.0, goal.y - 2.0) < 0.12
    assert perception.located()
    assert box.sigma < 0.1 and goal.sigma < 0.1


def test_uncertainty_grows_while_out_of_view_and_turning() -> None:
    perception = Perception()
    perception.seed("box", 2.0, 0.0, 0.05, stamp=0.0)
    perception.seed("goal", 4.0, 0.0, 0.05, stamp=0.0)
    start = perception.box
    assert start is not None
    theta = 0.0
    for tick in range(1, 60):  # turn in place, seeing nothing
        theta += 0.1
        perception.update(odom_at(0.0, 0.0, theta, 0.1 * tick), BlobList(blobs=[], stamp=0.0))
    box, goal = perception.box, perception.goal
    assert box is not None and goal is not None
    assert box.sigma > 2.0 * start.sigma
    assert goal.sigma > box.sigma  # twice as far: the heading drift displaces it more
    assert (box.x, box.y) == pytest.approx((2.0, 0.0))  # a static model: the mean stays


def test_box_estimate_is_pushed_ahead_by_a_robot_driving_into_it() -> None:
    perception = Perception()
    perception.seed("box", 0.5, 0.0, 0.05, stamp=0.0)
    perception.seed("goal", 3.0, 0.0, 0.05, stamp=0.0)
    for tick in range(1, 4):
        robot = perception.update(odom_at(0.1 * tick, 0.0, 0.0, 0.1 * tick))
    box = perception.box
    assert box is not None
    minimum = perception.config.robot_radius + 0.5 * perception.config.box_side
    # From the first pose (0.1 m) on, the odometry's motion is corrected by the calibration.
    gain = perception.config.calibration.forward_gain
    assert robot.x == pytest.approx(0.1 + 0.2 * gain, abs=1e-4)
    assert box.x == pytest.approx(robot.x + minimum, abs=1e-4)  # ahead of the calibrated pose


def test_blob_measurement_geometry() -> None:
    perception = Perception()
    odom = odom_at(1.0, 1.0, math.pi / 2, 0.0)
    goal = Blob(colour="goal", bearing=0.0, size=0.2, range=2.0)
    measured = perception.measurement(odom, goal)
    assert measured is not None
    z, r = measured
    assert z == pytest.approx([1.0, 3.0])
    # along the view (y) the range noise dominates, across it (x) the bearing noise
    assert r[1, 1] > r[0, 0] > 0.0


def test_cut_off_blob_counts_only_once_the_object_is_known() -> None:
    perception = Perception()
    odom = odom_at(0.0, 0.0, 0.0, 0.0)
    edge = 0.5 * perception.config.fov
    clipped = Blob(colour="goal", bearing=edge - 0.05, size=0.1, range=9.0)
    assert perception.measurement(odom, clipped) is None
    perception.seed("goal", 2.0, 0.3, 0.05, stamp=0.0)
    measured = perception.measurement(odom, clipped)
    assert measured is not None
    z, _ = measured
    assert math.hypot(*z) == pytest.approx(math.hypot(2.0, 0.3))  # range from the estimate


def test_task_state_comes_from_the_estimates() -> None:
    perception = Perception()
    with pytest.raises(ValueError, match="both box and goal"):
        perception.task_frame()
    perception.seed("box", 2.0, 2.0, 0.05, stamp=0.0)
    perception.seed("goal", 2.0, 4.0, 0.05, stamp=0.0)  # goal "up": the task frame turns
    odom = odom_at(2.0, 1.5, math.pi / 2, 0.0)  # below the box, facing up (the goal)
    assert perception.task_pose(odom) == pytest.approx((-0.5, 0.0, 0.0))
    assert perception.discretiser.parts(perception.state(odom)) == (0, 6, 0)


def test_gross_outliers_restart_the_filter_only_when_repeated() -> None:
    perception = Perception(PerceptionConfig(restart_after=3))
    perception.seed("goal", 2.0, 0.0, 0.02, stamp=0.0)
    far = BlobList(blobs=[Blob(colour="goal", bearing=0.0, size=0.2, range=3.5)], stamp=0.0)
    for index, expected_x in enumerate((2.0, 2.0, 3.5)):
        perception.update(odom_at(0.0, 0.0, 0.0, 0.2 * (index + 1)), far)
        goal = perception.goal
        assert goal is not None and goal.x == pytest.approx(expected_x, abs=1e-6)


def test_frames_closer_than_the_fuse_interval_are_not_fused_twice() -> None:
    perception = Perception(PerceptionConfig(fuse_interval=0.15))
    seen = BlobList(blobs=[Blob(colour="goal", bearing=0.0, size=0.2, range=2.0)], stamp=0.0)
    perception.update(odom_at(0.0, 0.0, 0.0, 0.0), seen)
    first = perception.goal
    perception.update(odom_at(0.0, 0.0, 0.0, 0.1), seen)
    second = perception.goal
    perception.update(odom_at(0.0, 0.0, 0.0, 0.2), seen)
    third = perception.goal
    assert first is not None and second is not None and third is not None
    assert second.sigma >= first.sigma > third.sigma


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="bearing_sigma"):
        PerceptionConfig(bearing_sigma=0.0)
    with pytest.raises(ValueError, match="edge_margin"):
        PerceptionConfig(edge_margin=1.0)
    with pytest.raises(ValueError, match="colour"):
        Perception().seed("wall", 0.0, 0.0, 0.1, 0.0)  # type: ignore[arg-type]
    assert np.isfinite(PerceptionConfig().gate)


class GeneralFilter:
    """The reference of :class:`ObjectFilter`: filterpy's general path, a ``predict`` on every
    growth of the noise and ``update`` with numpy's inverse; the gate and sigma by numpy's
    general linear algebra."""

    def __init__(self) -> None:
        self.kf = KalmanFilter(dim_x=2, dim_z=2)
        self.kf.F = np.eye(2)
        self.kf.H = np.eye(2)
        self.reset()

    def reset(self) -> None:
        self.initialised, self.seen, self.fused, self.outliers = False, 0.0, -math.inf, 0

    @property
    def position(self) -> tuple[float, float]:
        return float(self.kf.x[0]), float(self.kf.x[1])

    def grow(self, variance: float) -> None:
        if self.initialised:
            self.kf.predict(Q=np.eye(2) * variance)

    def keep_away(self, x: float, y: float, distance: float) -> None:
        if not self.initialised:
            return
        offset = self.kf.x - np.array([x, y])
        gap = float(np.linalg.norm(offset))
        if 1e-9 <= gap < distance:
            self.kf.x = np.array([x, y]) + offset * (distance / gap)

    def correct(self, z: np.ndarray, r: np.ndarray, stamp: float, gate: float,
                restart_after: int) -> None:
        self.fused = stamp
        if self.initialised:
            d = z - self.kf.x
            if d @ np.linalg.inv(self.kf.P + r) @ d <= gate:
                self.kf.update(z, R=r)
                self.seen, self.outliers = stamp, 0
                return
            self.outliers += 1
            if self.outliers < restart_after:
                return
        self.kf.x, self.kf.P = z.copy(), r.copy()
        self.initialised, self.seen, self.outliers = True, stamp, 0

    def sigma(self) -> float | None:
        return float(np.sqrt(np.linalg.eigvalsh(self.kf.P).max())) if self.initialised else None

    def estimate(self) -> Estimate | None:
        if not self.initialised:
            return None
        return Estimate(*self.position, self.kf.P.copy(), self.seen)


@pytest.mark.parametrize("task", ["approach_a", "turn"])
def test_fast_filters_follow_filterpy_general_path_on_the_same_inputs(task: str) -> None:
    """Two seeds x three episodes (at most 25 steps each) of a sub-task env: a second
    perception on filterpy's general path, fed every tick's odometry, blobs and sonars, holds
    the same estimates (1e-12) after every step, and sees the same things (located or not)."""
    env = make_env(task)
    sim = env.unwrapped.sim
    fast = sim.perception
    general = Perception(fast.config, fast.discretiser)
    general._filters = {"box": GeneralFilter(), "goal": GeneralFilter()}  # type: ignore[dict-item]
    fast_update, fast_reset, fast_seed = fast.update, fast.reset, fast.seed

    def update(*args: Any) -> Odometry:
        general.update(*args)
        return fast_update(*args)

    def reset() -> None:
        general.reset()
        fast_reset()

    def seed(*args: Any) -> None:
        general.seed(*args)
        fast_seed(*args)

    fast.update, fast.reset, fast.seed = update, reset, seed  # type: ignore[method-assign]
    compared = 0

    def check() -> None:
        nonlocal compared
        for name in ("box", "goal"):
            a, b = getattr(fast, name), getattr(general, name)
            assert (a is None) == (b is None)
            if a is not None and b is not None:
                assert (a.x, a.y, a.stamp) == pytest.approx((b.x, b.y, b.stamp), abs=1e-12)
                assert np.allclose(a.covariance, b.covariance, rtol=0.0, atol=1e-12)
                assert a.sigma == pytest.approx(b.sigma, abs=1e-12)
                compared += 1
        assert fast.located() == general.located()

    step = env.step

    def checked_step(action: int) -> Any:
        out = step(action)
        check()
        return out

    env.step = checked_step  # type: ignore[method-assign]
    try:
        for seed_ in (0, 1):
            agent = (make_turn_agent if task == "turn" else make_approach_agent)("sspql",
                                                                              seed=seed_)
            train(agent, env, 3, seed=seed_, max_steps=25)
    finally:
        env.close()
    assert compared > 50


def test_reading_an_estimate_changes_nothing_it_later_computes() -> None:
    """A recorded run reads the estimates every few ticks, an unrecorded replay never: both
    must compute the same floats (the lazy predict step is applied only at a correction)."""
    read, unread = Perception(), Perception()
    for perception in (read, unread):
        perception.seed("box", 2.0, 0.0, 0.05, stamp=0.0)
        perception.seed("goal", 4.0, 0.0, 0.05, stamp=0.0)
    frame = BlobList(blobs=[Blob(colour="box", bearing=0.01, size=0.15, range=2.0)], stamp=0.0)
    theta = 0.0
    for tick in range(1, 80):
        theta += 0.013
        odom = odom_at(0.01 * tick, 0.0, theta, 0.1 * tick)
        blobs = frame if tick % 10 == 0 else BlobList(blobs=[], stamp=0.0)
        for perception in (read, unread):
            perception.update(odom, blobs)
        if tick % 3 == 0:
            assert read.box is not None and read.goal is not None and read.box.sigma > 0.0
    for colour in ("box", "goal"):
        mine, theirs = getattr(read, colour), getattr(unread, colour)
        assert (mine.x, mine.y, mine.covariance.tolist()) == (
            theirs.x, theirs.y, theirs.covariance.tolist())


@pytest.mark.parametrize(
    ("goal", "hidden"),
    [((4.0, 0.0), True), ((4.0, 0.1), True), ((4.0, 1.0), False), ((0.8, 0.0), False),
     ((-2.0, 0.0), False)],
)
def test_goal_hidden_when_the_box_stands_in_its_line_of_sight(
    goal: tuple[float, float], hidden: bool
) -> None:
    perception = Perception()
    perception.seed("box", 1.0, 0.0, 0.05, stamp=0.0)
    perception.seed("goal", *goal, 0.05, stamp=0.0)
    assert perception.goal_hidden(odom_at(0.0, 0.0, 0.0, 0.0)) is hidden


def test_approach_looks_only_for_what_a_look_could_see() -> None:
    """With ``bounded_look``: a far box may be proportionally less certain, and a goal the box
    hides is not looked for; without it, any estimate beyond ``relocalise_sigma`` is stale."""
    bounded = SearchRule(PrimitiveExecutor(), SearchConfig()).look_needed
    paper = SearchRule(PrimitiveExecutor(), SearchConfig(bounded_look=False)).look_needed
    robot = odom_at(0.0, 0.0, 0.0, 0.0)
    far = Perception()
    far.seed("box", 3.0, 1.0, 0.5, stamp=0.0)  # 3.2 m away, known to 0.5 m
    far.seed("goal", 3.0, 3.0, 0.1, stamp=0.0)
    assert not bounded(robot, far) and paper(robot, far)
    near = Perception()
    near.seed("box", 1.0, 0.0, 0.5, stamp=0.0)
    near.seed("goal", 3.0, 0.0, 0.1, stamp=0.0)
    assert bounded(robot, near)
    behind = Perception()
    behind.seed("box", 1.0, 0.0, 0.05, stamp=0.0)
    behind.seed("goal", 3.0, 0.0, 1.0, stamp=0.0)  # lost, but behind the box from here
    assert not bounded(robot, behind) and paper(robot, behind)
    assert bounded(odom_at(1.0, 1.5, 0.0, 0.0), behind)  # from the side it is in view
    never = SearchRule(PrimitiveExecutor(), SearchConfig(relocalise=False)).look_needed
    assert not never(robot, near)  # the paper's task: approach never looks
