"""States, region "A" and the sub-task rewards (SPEC "States", Fig. 8)."""

from __future__ import annotations

import math

import msgspec
import pytest

from controller.task.discretiser import Discretiser, DiscretiserConfig

EPS = 1e-9


@pytest.fixture
def disc() -> Discretiser:
    return Discretiser()


def test_default_sizes(disc: Discretiser) -> None:
    assert (disc.n_rings, disc.n_cells, disc.n_states) == (3, 36, 432)


def test_ring_boundaries(disc: Discretiser) -> None:
    assert disc.ring(0.0) == 0
    assert disc.ring(0.8 - EPS) == 0
    assert disc.ring(0.8) == 1
    assert disc.ring(1.4 - EPS) == 1
    assert disc.ring(1.4) == 2
    assert disc.ring(100.0) == 2


def test_bearing_sector_boundaries(disc: Discretiser) -> None:
    for k in range(12):
        start = math.radians(30 * k)
        assert disc.sector(start + 1e-6) == k
        assert disc.sector(start + math.radians(30) - 1e-6) == k
    assert disc.sector(-1e-6) == 11
    assert disc.sector(math.pi) == 6
    assert disc.sector(math.pi - 1e-6) == 5


def test_heading_sectors_are_centred(disc: Discretiser) -> None:
    assert disc.heading_sector(0.0) == 0
    assert disc.heading_sector(math.radians(14.9)) == 0
    assert disc.heading_sector(math.radians(-14.9)) == 0
    assert disc.heading_sector(math.radians(15.1)) == 1
    assert disc.heading_sector(math.radians(-15.1)) == 11
    assert disc.heading_sector(math.pi) == 6
    assert disc.heading_sector(math.radians(90)) == 3


def test_state_ids_cover_0_to_431(disc: Discretiser) -> None:
    ids = {disc.compose(r, s, h) for r in range(3) for s in range(12) for h in range(12)}
    assert ids == set(range(432))
    assert disc.parts(disc.compose(2, 7, 11)) == (2, 7, 11)


def test_state_of_a_pose(disc: Discretiser) -> None:
    # 0.5 m straight behind the box (bearing 180 deg), facing the goal: region A, heading 0.
    state = disc.state(-0.5, 0.0, 0.0)
    assert disc.parts(state) == (0, 6, 0)
    assert disc.in_region_a(state)
    # 0.5 m behind-left (bearing 170 deg): sector 5, still A
    x, y = 0.5 * math.cos(math.radians(170)), 0.5 * math.sin(math.radians(170))
    assert disc.parts(disc.state(x, y, math.pi / 2)) == (0, 5, 3)


def test_region_a(disc: Discretiser) -> None:
    a_states = disc.region_a_states()
    assert len(a_states) == 24
    assert all(disc.in_region_a(s) for s in a_states)
    assert sum(disc.in_region_a(s) for s in range(432)) == 24
    assert not disc.in_region_a(disc.compose(1, 6, 0))  # ring 1 behind: not A
    assert not disc.in_region_a(disc.compose(0, 4, 0))


def _polar(distance: float, degrees: float) -> tuple[float, float]:
    return distance * math.cos(math.radians(degrees)), distance * math.sin(math.radians(degrees))


def test_distance_to_region_a(disc: Discretiser) -> None:
    assert disc.distance_to_region_a(*_polar(0.5, 180.0)) == 0.0
    assert disc.distance_to_region_a(*_polar(0.9, 180.0)) == pytest.approx(0.1)
    # 10 degrees past the 150-degree side at 0.5 m: the perpendicular to that side.
    assert disc.distance_to_region_a(*_polar(0.5, 140.0)) == pytest.approx(
        0.5 * math.sin(math.radians(10.0))
    )
    # Beyond the ring and past a side: the distance to the side's outer end.
    corner = _polar(0.8, 210.0)
    point = _polar(1.0, 230.0)
    assert disc.distance_to_region_a(*point) == pytest.approx(math.dist(corner, point))


def test_region_a_holds_within_its_margin_only_from_region_a(disc: Discretiser) -> None:
    in_a = disc.state(*_polar(0.5, 155.0), 0.0)
    assert disc.in_region_a(in_a)
    near = _polar(0.5, 145.0)  # 0.04 m past the 150-degree side, in sector 4
    far = _polar(0.5, 125.0)  # 0.21 m past it
    assert disc.parts(disc.state(*near, 0.0)) == (0, 4, 0)  # no previous: the sharp boundary
    assert disc.parts(disc.state(*near, 0.0, previous=in_a)) == (0, 5, 0)
    assert disc.parts(disc.state(*near, math.pi, previous=in_a)) == (0, 5, 6)  # heading kept
    assert disc.parts(disc.state(*far, 0.0, previous=in_a)) == (0, 4, 0)
    outside = disc.compose(0, 4, 0)
    assert disc.parts(disc.state(*near, 0.0, previous=outside)) == (0, 4, 0)
    behind = _polar(0.85, 200.0)  # 0.05 m beyond ring 0, sector 6
    assert disc.parts(disc.state(*behind, 0.0, previous=in_a)) == (0, 6, 0)
    sharp = Discretiser(DiscretiserConfig(region_a_margin=0.0))  # the paper's task
    assert sharp.parts(sharp.state(*near, 0.0, previous=in_a)) == (0, 4, 0)


def test_turn_index_round_trip(disc: Discretiser) -> None:
    indices = [disc.turn_index(s) for s in disc.region_a_states()]
    assert sorted(indices) == list(range(24))
    assert all(disc.turn_state(disc.turn_index(s)) == s for s in disc.region_a_states())
    assert disc.turn_index(disc.compose(0, 5, 3)) == 3
    assert disc.turn_index(disc.compose(0, 6, 3)) == 15
    # outside A: the A cell on the same side, same heading
    assert disc.turn_index(disc.compose(1, 4, 2)) == 2
    assert disc.turn_index(disc.compose(0, 8, 2)) == 14


def test_approach_outcome(disc: Discretiser) -> None:
    assert disc.approach_outcome(disc.compose(0, 6, 7)) == (1.0, True)
    step = disc.config.approach_step_reward
    assert step < 0.0  # the robot's task: each step short of "A" costs
    assert disc.approach_outcome(disc.compose(1, 6, 0)) == (step, False)
    paper = Discretiser(DiscretiserConfig(approach_step_reward=0.0))
    assert paper.approach_outcome(paper.compose(1, 6, 0)) == (0.0, False)
    assert set(disc.approach_goal_states()) == set(disc.region_a_states())


def test_cells_to_region_a_count_rings_and_sectors_around_the_box(disc: Discretiser) -> None:
    assert disc.cells_to_region_a(disc.compose(0, 5, 3)) == 0
    assert disc.cells_to_region_a(disc.compose(0, 0, 3)) == 5  # in front of the box
    assert disc.cells_to_region_a(disc.compose(2, 11, 0)) == 2 + 5
    assert disc.cells_to_region_a(disc.compose(1, 7, 0)) == 1 + 1


def test_approach_shaping_rewards_progress_and_keeps_the_goal_best() -> None:
    # the cells' term alone (off in both tasks: an option for experiments)
    disc = Discretiser(DiscretiserConfig(approach_shaping=0.1, approach_heading_shaping=0.0))
    weight, gamma = disc.config.approach_shaping, disc.config.shaping_gamma
    far, nearer = disc.compose(2, 1, 0), disc.compose(1, 2, 0)  # 6 cells out, then 4
    reward, terminated = disc.approach_outcome(nearer, far)
    step = disc.config.approach_step_reward
    assert not terminated and reward == pytest.approx(step + weight * (gamma * -4 + 6))
    back, _ = disc.approach_outcome(far, nearer)
    assert back < 0.0 < reward  # moving away costs, moving closer pays
    entering, done = disc.approach_outcome(disc.compose(0, 6, 0), disc.compose(1, 6, 0))
    assert done and entering == pytest.approx(1.0 + weight * 1)
    paper = Discretiser(
        DiscretiserConfig(
            approach_shaping=0.0, approach_heading_shaping=0.0, approach_step_reward=0.0
        )
    )
    assert paper.approach_outcome(nearer, far) == (0.0, False)


def test_the_course_leads_round_the_box_to_region_a(disc: Discretiser) -> None:
    radius = disc.config.course_radius
    target = (-(radius + disc.config.ring_bounds[0]) / 2.0, 0.0)  # the middle of "A"
    for ring, centre in {1: 1.1, 2: 1.9}.items():
        for sector in range(12):
            bearing = math.radians(30.0 * sector + 15.0)
            x, y = centre * math.cos(bearing), centre * math.sin(bearing)
            course = disc.course(ring, sector)
            step_x, step_y = x + 0.3 * math.cos(course), y + 0.3 * math.sin(course)
            # a forward step along the course gets nearer the middle of "A"...
            before = math.hypot(x - target[0], y - target[1])
            assert math.hypot(step_x - target[0], step_y - target[1]) < before
            # ...without cutting through the box
            assert math.hypot(step_x, step_y) >= radius - 1e-9
    for sector in range(12):  # ring 0: round the box, 15 degrees in from the tangent
        bearing = 30.0 * sector + 15.0
        turn = 105.0 if sector < 6 else -105.0  # by +y above the box-goal line, -y below
        expected = math.radians(bearing + turn)
        assert math.remainder(disc.course(0, sector) - expected, 2 * math.pi) == pytest.approx(0.0)
    for ring in range(3):  # mirrored below the box-goal line, never on a sector's edge
        for sector in range(12):
            course, mirrored = disc.course(ring, sector), disc.course(ring, 11 - sector)
            assert math.remainder(mirrored + course, 2.0 * math.pi) == pytest.approx(0.0)
            on = disc.heading_sector(course)
            assert disc.heading_sector(mirrored) == (12 - on) % 12
    assert math.sin(disc.course(1, 0)) > 0.0  # from the goal side, round by +y
    assert abs(math.remainder(disc.course(2, 5), 2.0 * math.pi)) < math.radians(30.0)


def test_heading_shaping_rewards_turning_onto_the_course(disc: Discretiser) -> None:
    step, weight = disc.config.approach_step_reward, disc.config.approach_heading_shaping
    assert weight > 0.0
    ring, sector = 1, 0  # the goal side: the course is about 170 degrees
    on = disc.heading_sector(disc.course(ring, sector))
    assert disc.headings_off_course(disc.compose(ring, sector, on)) == 0
    assert disc.headings_off_course(disc.compose(ring, sector, (on + 6) % 12)) == 6
    away = disc.compose(ring, sector, (on + 3) % 12)
    nearer = disc.compose(ring, sector, (on + 2) % 12)
    towards, _ = disc.approach_outcome(nearer, away)
    back, _ = disc.approach_outcome(away, nearer)
    assert towards == pytest.approx(step + weight) and back == pytest.approx(step - weight)
    # potential-based: a turn undone by the opposite turn pays the step costs alone
    assert towards + back == pytest.approx(2.0 * step)
    paper = Discretiser(DiscretiserConfig(approach_heading_shaping=0.0))
    assert paper.approach_outcome(nearer, away) == (step, False)
    with pytest.raises(ValueError, match="approach_heading_shaping"):
        DiscretiserConfig(approach_heading_shaping=-0.1)
    with pytest.raises(ValueError, match="course_radius"):
        DiscretiserConfig(course_radius=0.0)
    with pytest.raises(ValueError, match="course_radius"):
        DiscretiserConfig(course_radius=0.9)  # beyond ring 0


def test_turn_outcome(disc: Discretiser) -> None:
    assert disc.turn_outcome(disc.compose(0, 5, 0)) == (1.0, True)
    assert disc.turn_outcome(disc.compose(0, 6, 3)) == (0.0, False)
    assert disc.turn_outcome(disc.compose(0, 7, 0)) == (-1.0, True)  # left A: failure
    assert Discretiser.turn_goal_states() == [0, 12]
    paper = Discretiser(DiscretiserConfig(turn_failure_reward=0.0))
    assert paper.turn_outcome(disc.compose(0, 7, 0)) == (0.0, True)


def test_bad_input_is_refused(disc: Discretiser) -> None:
    with pytest.raises(ValueError, match="state must be in 0..431"):
        disc.parts(432)
    with pytest.raises(TypeError, match="state must be an int"):
        disc.parts(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="turn index"):
        disc.turn_state(24)
    with pytest.raises(ValueError, match="finite"):
        disc.state(math.nan, 0.0, 0.0)


def test_config_validation_and_custom_rings() -> None:
    with pytest.raises(ValueError, match="increase strictly"):
        DiscretiserConfig(ring_bounds=(1.0, 0.5))
    with pytest.raises(ValueError, match="> 0"):
        DiscretiserConfig(ring_bounds=(-1.0,))
    with pytest.raises(ValueError, match="turn_failure_reward"):
        DiscretiserConfig(turn_failure_reward=1.0)
    with pytest.raises(ValueError, match="approach_shaping"):
        DiscretiserConfig(approach_shaping=math.inf)
    with pytest.raises(ValueError, match="approach_step_reward"):
        DiscretiserConfig(approach_step_reward=0.5)
    with pytest.raises(ValueError, match="region_a_margin"):
        DiscretiserConfig(region_a_margin=-0.1)
    with pytest.raises(msgspec.ValidationError, match="increase strictly"):
        msgspec.json.decode(b'{"ring_bounds": [2.0, 1.0]}', type=DiscretiserConfig)
    custom = Discretiser(DiscretiserConfig(ring_bounds=(0.5, 1.0, 2.0), course_radius=0.45))
    assert custom.n_states == 4 * 12 * 12
    assert custom.ring(1.5) == 2
