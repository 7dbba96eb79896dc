"""The sonar ring and the camera against known geometry (sim.sensors)."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from interfaces.messages import SonarGeometry, SonarScan
from sim.geometry import ray_to_square, square_angular_extent, wrap_angle
from sim.noise import NormalStream
from sim.sensors import (
    Camera,
    CameraConfig,
    ObjectView,
    SonarConfig,
    SonarRing,
    Viewpoint,
    camera_view,
)
from sim.world import Pose, World

BOX = Pose(2.0, 2.0, 0.0)
EXACT_CAMERA = CameraConfig(bearing_std=0.0, size_std=0.0, miss_prob=0.0)
FRONT, LEFT = 0, 4
"""Indices of the forward and the left sonar of the default ring."""


def world_at(robot: Pose, box: Pose = BOX, seed: int = 0) -> World:
    world = World(seed=seed)
    world.reset(robot=robot, box=box)
    return world


def scans_over_ticks(ring: SonarRing, world: World, scans: int) -> list[SonarScan]:
    """``scans`` scans of a robot standing still, one per tick (a scan's noise is drawn from
    its tick: two scans in one tick read the same)."""
    readings = []
    for _ in range(scans):
        readings.append(ring.scan(world))
        world.step(0.0, 0.0)
    return readings


def mean_ranges(ring: SonarRing, world: World, scans: int = 40) -> list[float]:
    readings = scans_over_ticks(ring, world, scans)
    return [
        statistics.fmean(r.ranges[i] for r in readings if r.valid[i])
        for i in range(len(ring.geometry.angles))
    ]


def test_sonar_reads_the_distance_to_a_wall() -> None:
    # Robot centre 1.0 m from the right wall and from the top wall; transducers on the rim.
    world = world_at(Pose(4.0, 3.0, 0.0))
    ring = SonarRing(seed=1)
    expected = 1.0 - ring.config.mount_radius
    one = ring.scan(world)
    if one.valid[FRONT]:
        assert one.ranges[FRONT] == pytest.approx(expected, abs=0.06)
    ranges = mean_ranges(ring, world)
    assert ranges[FRONT] == pytest.approx(expected, abs=0.01)
    assert ranges[LEFT] == pytest.approx(expected, abs=0.01)


def test_sonar_sees_the_box() -> None:
    world = world_at(Pose(1.0, 2.0, 0.0))
    ring = SonarRing(seed=2)
    near_face = BOX.x - 0.15
    assert mean_ranges(ring, world)[FRONT] == pytest.approx(near_face - 1.18, abs=0.01)


def test_sonar_beam_width_catches_an_object_off_the_axis() -> None:
    # The box centre is 6 degrees left of the forward sonar's axis: the axis ray misses
    # (the box spans about +-4.3 degrees at 2 m) but the beam's edge rays hit it.
    robot = Pose(0.5, 2.0 - 2.0 * math.tan(math.radians(6.0)), 0.0)
    world = world_at(robot, Pose(2.5, 2.0, 0.0))
    narrow = SonarGeometry(angles=[0.0], beam_width=1e-3, min_range=0.1, max_range=5.0)
    wide = SonarGeometry(angles=[0.0], beam_width=math.radians(15.0), min_range=0.1, max_range=5.0)
    quiet = SonarConfig(range_std=0.0, range_std_rel=0.0, dropout_prob=0.0)
    assert SonarRing(narrow, config=quiet).scan(world).ranges[0] > 4.0  # the far wall
    assert SonarRing(wide, config=quiet).scan(world).ranges[0] < 2.0  # the box


def test_sonar_reports_max_range_when_nothing_is_within_range() -> None:
    geometry = SonarGeometry(angles=[0.0, math.pi], beam_width=0.2, min_range=0.1, max_range=0.5)
    scan = SonarRing(geometry, seed=0).scan(world_at(Pose(3.5, 3.0, 0.0)))
    assert scan.ranges == [0.5, 0.5]
    assert scan.max_range == 0.5


def test_sonar_dropouts_are_flagged_invalid_at_max_range() -> None:
    world = world_at(Pose(4.0, 3.0, 0.0))
    scan = SonarRing(config=SonarConfig(dropout_prob=1.0), seed=0).scan(world)
    assert not any(scan.valid)
    assert set(scan.ranges) == {scan.max_range}
    ring = SonarRing(config=SonarConfig(dropout_prob=0.25), seed=0)
    flags = [v for scan in scans_over_ticks(ring, world, 50) for v in scan.valid]
    assert flags.count(False) / len(flags) == pytest.approx(0.25, abs=0.05)


def test_sonar_scan_is_stamped_fresh_and_seeded() -> None:
    world = world_at(Pose(4.0, 3.0, 0.0))
    world.step(0.0, 0.0)
    scan = SonarRing(seed=4).scan(world)
    assert (scan.stamp, scan.tick) == (pytest.approx(0.1), 1)
    assert scan.ages == [0.0] * 16
    assert scan == SonarRing(seed=4).scan(world)
    assert scan != SonarRing(seed=5).scan(world)


def test_camera_sees_the_box_ahead_and_the_goal_is_occluded_behind_it() -> None:
    # Robot, box and goal on one line: the box hides the goal marker.
    blobs = Camera(EXACT_CAMERA).observe(world_at(Pose(1.0, 2.0, 0.0))).blobs
    assert [b.colour for b in blobs] == ["box"]
    box = blobs[0]
    assert box.bearing == pytest.approx(0.0, abs=1e-12)
    assert box.size == pytest.approx(2.0 * math.atan(0.15 / 0.85))
    assert box.range == pytest.approx(1.0)


def test_camera_sees_nothing_when_facing_away() -> None:
    world = world_at(Pose(1.0, 2.0, math.pi))
    assert Camera(EXACT_CAMERA).observe(world).blobs == []


def test_camera_sees_the_goal_marker_when_the_box_is_off_the_line() -> None:
    # The box is 45 degrees to the left: outside the 60 degree field of view.
    blobs = Camera(EXACT_CAMERA).observe(world_at(Pose(1.0, 2.0, 0.0), Pose(2.0, 3.0, 0.0))).blobs
    assert [b.colour for b in blobs] == ["goal"]
    goal = blobs[0]
    assert goal.bearing == pytest.approx(0.0, abs=1e-12)
    assert goal.size == pytest.approx(2.0 * math.asin(0.2 / 3.0))
    assert goal.range == pytest.approx(3.0)


def test_camera_bearing_is_left_positive() -> None:
    blobs = Camera(EXACT_CAMERA).observe(world_at(Pose(1.0, 2.0, -0.2))).blobs
    assert blobs[0].colour == "box"
    assert blobs[0].bearing == pytest.approx(0.2, abs=0.01)


def test_camera_clips_objects_at_the_edge_of_the_field_of_view() -> None:
    # Box centre exactly at the left edge of the 60 degree view: half of it is in the image.
    world = world_at(Pose(1.0, 2.0, -math.radians(30.0)))
    (view,) = [v for v in camera_view(world, EXACT_CAMERA) if v.colour == "box"]
    assert view.left == pytest.approx(math.radians(30.0))
    assert view.right == pytest.approx(math.radians(30.0) - 0.5 * 2.0 * math.atan(0.15 / 0.85))
    world = world_at(Pose(1.0, 2.0, -math.radians(45.0)))
    assert all(v.colour != "box" for v in camera_view(world, EXACT_CAMERA))


def test_camera_range_limit() -> None:
    # Box 4.2 m away (beyond 4 m), goal 3.7 m away in front of it: only the goal is seen.
    world = world_at(Pose(0.3, 2.0, 0.0), Pose(4.5, 2.0, 0.0))
    assert [b.colour for b in Camera(EXACT_CAMERA).observe(world).blobs] == ["goal"]


def test_camera_noise_and_missed_detections() -> None:
    world = world_at(Pose(1.0, 2.0, 0.0))
    camera = Camera(CameraConfig(bearing_std=0.02, size_std=0.05, miss_prob=0.3), seed=3)
    frames = [camera.observe(world).blobs for _ in range(400)]
    seen = [blobs[0] for blobs in frames if blobs]
    assert len(seen) / len(frames) == pytest.approx(0.7, abs=0.06)
    assert statistics.stdev(b.bearing for b in seen) == pytest.approx(0.02, rel=0.2)
    assert statistics.fmean(b.range for b in seen) == pytest.approx(1.0, abs=0.02)
    assert statistics.stdev(b.range for b in seen) > 0.01  # range follows the noisy size


def test_camera_is_seeded() -> None:
    world = world_at(Pose(1.0, 2.0, 0.0))
    runs = [[Camera(seed=s).observe(world) for _ in range(20)] for s in (6, 6, 7)]
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_a_scan_draws_what_a_fresh_generator_at_its_tick_draws() -> None:
    """The ring keeps one Philox generator and resets it per scan: the dropouts and noise of
    each tick are those of ``Philox(key=seed's two words as ints, counter=[0, tick, 0, 0])``
    (the generator every scan was built as), whatever was scanned before, and a ring reseeded
    reads as one built with the new seed."""
    geometry = SonarGeometry(angles=[0.0], beam_width=0.1, min_range=0.0, max_range=50.0)
    config = SonarConfig(range_std=1.0, range_std_rel=0.0, dropout_prob=0.0, rays_per_beam=1)
    world = world_at(Pose(1.0, 1.0, 0.0))  # 4 m to the wall ahead (x = 5), the box off-axis
    reseeded = SonarRing(geometry, config=config, seed=1)
    for seed in (7, 2**40 + 3):
        ring = SonarRing(geometry, config=config, seed=seed)
        reseeded.reseed(seed)
        key = [int(k) for k in np.random.SeedSequence(seed).generate_state(2, np.uint64)]
        for tick in (3, 0, 3, 11):
            while world.tick != tick:
                if world.tick > tick:
                    world.reset(robot=Pose(1.0, 1.0, 0.0), box=BOX)
                else:
                    world.step(0.0, 0.0)
            rng = np.random.Generator(np.random.Philox(key=key, counter=[0, tick, 0, 0]))
            rng.random(1)  # the dropout draw
            expected = 5.0 - 1.0 - config.mount_radius + float(rng.standard_normal(1)[0])
            assert ring.scan(world).ranges[0] == pytest.approx(expected, abs=1e-12)
            assert reseeded.scan(world).ranges == ring.scan(world).ranges


def reference_view(world: World, config: CameraConfig) -> list[ObjectView]:
    """The camera's views by the plain geometry: every silhouette worked out and clipped (no
    early answer, no viewpoint kept)."""
    robot, box, half_fov = world.robot, world.box_square, 0.5 * config.fov
    views = []

    def clip(colour: str, right: float, left: float, distance: float) -> None:
        right, left = max(right, -half_fov), min(left, half_fov)
        if right < left:
            views.append(ObjectView(colour, right, left, distance))  # type: ignore[arg-type]

    distance = math.hypot(box.x - robot.x, box.y - robot.y)
    extent = square_angular_extent(robot.x, robot.y, box)
    if distance <= config.max_range and extent is not None:
        right = wrap_angle(extent[0] - robot.theta)
        clip("box", right, right + extent[1] - extent[0], distance)
    gx, gy = world.goal
    distance = math.hypot(gx - robot.x, gy - robot.y)
    radius = 0.5 * world.config.goal_marker_width
    if radius < distance <= config.max_range:
        dx, dy = (gx - robot.x) / distance, (gy - robot.y) / distance
        if ray_to_square(robot.x, robot.y, dx, dy, box) >= distance:
            centre = wrap_angle(math.atan2(dy, dx) - robot.theta)
            half = math.asin(radius / distance)
            clip("goal", centre - half, centre + half, distance)
    return views


def test_camera_views_are_the_plain_geometrys_to_the_bit_turning_or_not() -> None:
    """A kept viewpoint (a robot turning in place) and the early answer for a box surely out
    of view change no view: over random scenes and whole turns, every view equals the plain
    geometry's, float for float; the viewpoint is kept while the robot only turns."""
    rng = np.random.default_rng(5)
    config, seen = CameraConfig(), set[str]()
    for _ in range(60):
        x, y, theta = rng.uniform((1.0, 1.0, -math.pi), (4.0, 3.0, math.pi)).tolist()
        box = Pose(x, y, theta)
        while True:
            x, y, theta = rng.uniform((0.3, 0.3, -math.pi), (4.7, 3.7, math.pi)).tolist()
            robot = Pose(x, y, theta)
            if math.hypot(robot.x - box.x, robot.y - box.y) > 0.45:
                break
        world = world_at(robot, box)
        kept: Viewpoint | None = None
        for tick in range(90):  # a little more than a turn at 0.8 rad/s
            viewpoint = Viewpoint.of(world, kept)
            assert tick == 0 or viewpoint is kept
            views = camera_view(world, config, viewpoint)
            assert views == reference_view(world, config) == camera_view(world, config)
            seen.update(view.colour for view in views)
            kept = viewpoint
            world.step(0.0, 0.8)
        world.step(0.3, 0.0)
        assert Viewpoint.of(world, kept) is not kept  # moved: seen afresh
    assert seen == {"box", "goal"}


def test_normal_stream_serves_one_block_in_slices() -> None:
    """Served a slice at a time, the numbers are the block's; the generator moves on by a
    whole block when one is drawn, as the camera's detection draws from it see."""
    stream, rng = NormalStream(5), np.random.default_rng(5)
    served = [stream() for _ in range(5000)]
    blocks = rng.standard_normal(4096).tolist() + rng.standard_normal(4096).tolist()
    assert served == blocks[:5000]
    assert stream.rng.random() == rng.random()  # both two whole blocks on
