"""States of the box-pushing task (SPEC "States", Fig. 8): rings x bearing sectors x headings.

The robot's position in the task frame (box at the origin, goal on +x) falls in a distance
ring from the box and a 30-degree bearing sector (sector k covers [30k, 30k + 30) degrees);
cell = ring * 12 + sector. Its task-frame heading falls in one of 12 sectors centred on 30h
degrees (sector 0 is [-15, 15): facing the goal direction). State = cell * 12 + heading: 432
states with the default 3 rings.

Region "A" is the cell pair behind the box (ring 0, sectors 5 and 6: bearing 150..210 deg).
The ``turn`` sub-task lives there: turn index = (sector - 5) * 12 + heading, 24 states.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import msgspec
import numpy as np

from controller.task.frame import TaskFrame

N_SECTORS = 12
"""Bearing sectors of the robot seen from the box (30 degrees each)."""

N_HEADINGS = 12
"""Heading sectors of the robot in the task frame (30 degrees each)."""

SECTOR_WIDTH = 2.0 * math.pi / N_SECTORS
HEADING_WIDTH = 2.0 * math.pi / N_HEADINGS

REGION_A_SECTORS = (5, 6)
"""Bearing sectors of region "A" in ring 0: 150..180 and 180..210 degrees, behind the box."""

N_TURN_STATES = len(REGION_A_SECTORS) * N_HEADINGS
"""States of the ``turn`` sub-task (24)."""

GOAL_HEADING = 0
"""The heading sector that completes ``turn``: facing the goal direction."""


class DiscretiserConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Ring bounds (m from the box centre) and the learned sub-tasks' rewards.

    Ring i is [bound[i-1], bound[i]), the last is open. The defaults are the robot's task (see
    ``controller/task/README.md`` for each difference from the paper's, its reason and its
    measured effect; :data:`controller.task.presets.PAPER` restores the paper's task).
    """

    ring_bounds: tuple[float, ...] = (0.8, 1.4)
    """Ring 0: [0, 0.8), ring 1: [0.8, 1.4), ring 2: [1.4, inf). Region "A" (ring 0) is then
    0.47 m deep in front of the box's back face (the robot's centre stays 0.33 m from the
    box's), more than one forward step (0.3 m): with the paper-like (0.65, 1.2) it was 0.32 m,
    so any forward step away from the box left "A"."""
    turn_failure_reward: float = -1.0
    """Reward of the ``turn`` step that leaves region "A" (the paper: 0, like any step, so a
    learner starting from Q = 0 learns nothing from leaving)."""
    approach_shaping: float = 0.0
    """Weight of a potential-based shaping of ``approach`` (Ng, Harada and Russell 1999): each
    step also pays ``approach_shaping * (shaping_gamma * phi(s') - phi(s))`` with
    ``phi(s) = -(ring + bearing sectors to "A")`` (0 in "A"): a gradient over the cells. Off in
    both tasks: it tells the learner the map it should learn, so Q-learning learns approach as
    fast as SSPQL (0.03 already: SSPQL/Q total steps 1.03 and 1.21, seeds 0-5) and the task no
    longer shows what the learned model buys (without it 0.27 and 0.30, SSPQL's late steps
    1.5x and 1.4x the optimal policy's). Kept for experiments: ``controller/task/README.md``."""
    approach_heading_shaping: float = 0.05
    """Weight of a potential of ``approach``: ``phi(s) = -(heading sectors between the state's
    heading and its cell's course)``, the course being the direction of the shortest way from
    the cell's centre around the box (a disc of ``course_radius``) to the middle of region "A"
    (:meth:`Discretiser.course`). Without it every turn pays the step cost alone, and a left
    turn undone by a right one costs as little as a turn towards the way to "A". It says which
    way to face, not which cells lead to "A": that map is left to the learner. 0: no such term
    (the paper's reward)."""
    course_radius: float = 0.5
    """Radius (m) of the disc around the box centre that the course of
    ``approach_heading_shaping`` goes around: the robot's centre stays 0.39 m from the box's
    (its 0.18 m radius and the box's 0.21 m half-diagonal), and 0.1 m more."""
    approach_step_reward: float = -0.02
    """Reward of every ``approach`` step that does not reach "A" (the paper: 0). With 0, a
    primitive that changes nothing (stopped by a wall, or turning back and forth on one spot)
    keeps most of its value (0.8 of the state's per repeat) and the learner repeats it: in
    the late 500-step ``approach`` episodes of SSPQL, 30-40% of the steps returned to the
    state they left. A small cost per step makes every loop lose value until another action
    wins, and says "fewer steps is better" also where the shaping is flat (turns, big cells
    of the outer ring)."""
    turn_shaping: float = 0.2
    """Weight of the same shaping of ``turn`` with ``phi(s) = -(heading sectors to facing the
    goal)`` (0 once the step ends the sub-task): which way to turn shows after one try of
    each, where the paper's reward shows it only once the goal's value has spread back. 0:
    the paper's reward."""
    region_a_margin: float = 0.15
    """Hysteresis (m) of region "A" in ``turn``: a robot whose previous state was in "A" still
    counts as in it while its estimated position lies within this distance outside "A".
    Turning in place on the edge of "A" moves the estimated position only by estimate noise
    (a camera fix of the box at 0.4 m moves it by centimetres), and without a margin that
    noise alone ended turn episodes as failures. 0: the paper's sharp boundary."""
    shaping_gamma: float = 1.0
    """The discount of the shaping terms. 1: a pure progress reward, whose sum along any path
    is the potential's difference between its ends, so it only says which way is closer (with
    discounting it favours progress made early, which the fewest-steps goal wants anyway).
    The learners' 0.8 would leave the optimal policy exactly unchanged, but with a negative
    potential it pays ``0.2 * weight * distance`` per step for standing still: in ``turn``
    (6 seeds x 30 episodes) the learners then lingered far from the goal heading, SSPQL's
    success in episodes 16-30 26% against 52% with 1."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.turn_failure_reward) or self.turn_failure_reward > 0.0:
            raise ValueError(
                f"DiscretiserConfig.turn_failure_reward must be finite and <= 0, got "
                f"{self.turn_failure_reward}"
            )
        if not (math.isfinite(self.approach_step_reward) and self.approach_step_reward <= 0.0):
            raise ValueError(
                f"DiscretiserConfig.approach_step_reward must be finite and <= 0, got "
                f"{self.approach_step_reward}"
            )
        for name in ("approach_shaping", "approach_heading_shaping", "turn_shaping"):
            weight = getattr(self, name)
            if not (math.isfinite(weight) and weight >= 0.0):
                raise ValueError(f"DiscretiserConfig.{name} must be finite and >= 0, got {weight}")
        if not 0.0 < self.shaping_gamma <= 1.0:
            raise ValueError(
                f"DiscretiserConfig.shaping_gamma must be in (0, 1], got {self.shaping_gamma}"
            )
        if not (math.isfinite(self.region_a_margin) and self.region_a_margin >= 0.0):
            raise ValueError(
                f"DiscretiserConfig.region_a_margin must be finite and >= 0, got "
                f"{self.region_a_margin}"
            )
        bounds = self.ring_bounds
        if not bounds:
            raise ValueError("DiscretiserConfig.ring_bounds needs at least one bound")
        if not all(math.isfinite(b) and b > 0.0 for b in bounds):
            raise ValueError(f"DiscretiserConfig.ring_bounds must be finite and > 0: {bounds}")
        if any(b2 <= b1 for b1, b2 in zip(bounds, bounds[1:], strict=False)):
            raise ValueError(f"DiscretiserConfig.ring_bounds must increase strictly: {bounds}")
        if not 0.0 < self.course_radius < bounds[0]:
            raise ValueError(
                f"DiscretiserConfig.course_radius must be > 0 and below ring 0's bound, got "
                f"{self.course_radius}"
            )


class StateParts(NamedTuple):
    """A state id split into its ring, bearing sector and heading sector."""

    ring: int
    sector: int
    heading: int


class Outcome(NamedTuple):
    """What a learning step landing in a state pays and whether it ends the sub-task."""

    reward: float
    terminated: bool


class Discretiser:
    """Maps task-frame poses to state ids and says what each state means for the sub-tasks."""

    def __init__(self, config: DiscretiserConfig | None = None) -> None:
        self.config = config or DiscretiserConfig()
        self.n_rings = len(self.config.ring_bounds) + 1
        self.n_cells = self.n_rings * N_SECTORS
        self.n_states = self.n_cells * N_HEADINGS
        self._course_sectors = [
            self.heading_sector(self.course(ring, sector))
            for ring in range(self.n_rings)
            for sector in range(N_SECTORS)
        ]

    # -- pose -> state -------------------------------------------------------------------------

    def ring(self, distance: float) -> int:
        """The ring (0 = nearest) of a distance (m) from the box centre."""
        if not distance >= 0.0:
            raise ValueError(f"distance must be >= 0, got {distance}")
        for index, bound in enumerate(self.config.ring_bounds):
            if distance < bound:
                return index
        return self.n_rings - 1

    @staticmethod
    def sector(bearing: float) -> int:
        """The bearing sector of a task-frame bearing (rad): k covers [30k, 30k + 30) deg."""
        _check_finite("bearing", bearing)
        return int((bearing % (2.0 * math.pi)) // SECTOR_WIDTH) % N_SECTORS

    @staticmethod
    def heading_sector(heading: float) -> int:
        """The heading sector of a task-frame heading (rad): h is centred on 30h degrees."""
        _check_finite("heading", heading)
        shifted = (heading + HEADING_WIDTH / 2.0) % (2.0 * math.pi)
        return int(shifted // HEADING_WIDTH) % N_HEADINGS

    def state(self, x: float, y: float, heading: float, previous: int | None = None) -> int:
        """The state id of a task-frame pose (m, m, rad).

        With ``previous`` in region "A" (a ``turn`` step) a position within
        ``region_a_margin`` of "A" is still given the nearest "A" cell (hysteresis).
        """
        _check_finite("x", x)
        _check_finite("y", y)
        heading_sector = self.heading_sector(heading)
        state = self.compose(
            self.ring(math.hypot(x, y)), self.sector(math.atan2(y, x)), heading_sector
        )
        held = (
            previous is not None
            and not self.in_region_a(state)
            and self.in_region_a(previous)
            and self.distance_to_region_a(x, y) < self.config.region_a_margin  # 0: never
        )
        if not held:
            return state
        nearest = REGION_A_SECTORS[0] if y >= 0.0 else REGION_A_SECTORS[1]
        return self.compose(0, nearest, heading_sector)

    def state_in(self, frame: TaskFrame, x: float, y: float, theta: float) -> int:
        """The state id of a robot pose (m, m, rad) given in the frame ``frame`` was built in."""
        return self.state(*frame.pose(x, y, theta))

    def distance_to_region_a(self, x: float, y: float) -> float:
        """Distance (m) from a task-frame point to region "A" (the wedge of ring 0 between
        bearings 150 and 210 degrees); 0 inside it."""
        radius = self.config.ring_bounds[0]
        low, high = (REGION_A_SECTORS[0] * SECTOR_WIDTH, (REGION_A_SECTORS[-1] + 1) * SECTOR_WIDTH)
        bearing = math.atan2(y, x) % (2.0 * math.pi)
        distance = math.hypot(x, y)
        if low <= bearing <= high:
            return max(0.0, distance - radius)
        nearest = math.inf
        for edge in (low, high):  # the wedge's straight sides, from the box out to the ring
            along = min(max(x * math.cos(edge) + y * math.sin(edge), 0.0), radius)
            foot_x, foot_y = along * math.cos(edge), along * math.sin(edge)
            nearest = min(nearest, math.hypot(x - foot_x, y - foot_y))
        return nearest

    # -- ids -----------------------------------------------------------------------------------

    def compose(self, ring: int, sector: int, heading: int) -> int:
        """The state id of (ring, sector, heading)."""
        if not 0 <= ring < self.n_rings:
            raise ValueError(f"ring must be in 0..{self.n_rings - 1}, got {ring}")
        if not 0 <= sector < N_SECTORS:
            raise ValueError(f"sector must be in 0..{N_SECTORS - 1}, got {sector}")
        if not 0 <= heading < N_HEADINGS:
            raise ValueError(f"heading must be in 0..{N_HEADINGS - 1}, got {heading}")
        return (ring * N_SECTORS + sector) * N_HEADINGS + heading

    def parts(self, state: int) -> StateParts:
        """The (ring, sector, heading) of a state id."""
        self._check_state(state)
        cell, heading = divmod(int(state), N_HEADINGS)
        ring, sector = divmod(cell, N_SECTORS)
        return StateParts(ring, sector, heading)

    # -- region A and the sub-tasks --------------------------------------------------------------

    def in_region_a(self, state: int) -> bool:
        """Whether the robot's cell is region "A" (ring 0, behind the box)."""
        ring, sector, _ = self.parts(state)
        return ring == 0 and sector in REGION_A_SECTORS

    def region_a_states(self) -> list[int]:
        """Every state id whose cell is region "A" (24 with 12 headings)."""
        return [
            self.compose(0, sector, heading)
            for sector in REGION_A_SECTORS
            for heading in range(N_HEADINGS)
        ]

    def turn_index(self, state: int) -> int:
        """The ``turn`` state (0..23) of a state in region "A".

        For a state outside "A" (a ``turn`` episode that left it) the index of the "A" cell on
        the same side of the box's rear axis is returned (sector 5 for bearings below 180
        degrees, 6 otherwise) with the same heading, so that the failure step still has a valid
        ``turn`` observation; :meth:`turn_outcome` marks that step terminal.
        """
        ring, sector, heading = self.parts(state)
        if ring != 0 or sector not in REGION_A_SECTORS:
            sector = REGION_A_SECTORS[0] if sector < N_SECTORS // 2 else REGION_A_SECTORS[1]
        return (sector - REGION_A_SECTORS[0]) * N_HEADINGS + heading

    def turn_state(self, index: int) -> int:
        """The full state id of a ``turn`` state (0..23): undoes :meth:`turn_index` in "A"."""
        if not 0 <= index < N_TURN_STATES:
            raise ValueError(f"turn index must be in 0..{N_TURN_STATES - 1}, got {index}")
        offset, heading = divmod(int(index), N_HEADINGS)
        return self.compose(0, REGION_A_SECTORS[0] + offset, heading)

    def course(self, ring: int, sector: int) -> float:
        """The task-frame heading (rad) of the way from cell (``ring``, ``sector``) round the
        box to the middle of region "A" (bearing 180 degrees, halfway between
        ``course_radius`` and ring 0's bound). In ring 0 it is the tangent round the box,
        turned 15 degrees in towards it (the robot is as near the box as "A" is, and a
        straight line at "A" meets the box's corner). Farther out it is the shortest way from
        the cell's centre that keeps out of the disc of ``course_radius``: straight at "A"
        when that line clears the disc, else along the tangent to the disc. The way round is
        on the cell's side of the box-goal line (the goal side, bearing 0, goes round by
        +y)."""
        radius, inner = self.config.course_radius, self.config.ring_bounds[0]
        bearing = (sector + 0.5) * SECTOR_WIDTH
        side = 1.0 if math.sin(bearing) >= 0.0 else -1.0  # round the box by +y or by -y
        if ring == 0:  # a straight tangent drifts outwards: half a heading sector in
            return bearing + side * (math.pi / 2.0 + HEADING_WIDTH / 2.0)
        bounds = self.config.ring_bounds
        centre = (bounds[ring - 1] + bounds[ring]) / 2.0 if ring < len(bounds) else (
            bounds[-1] + 0.5)
        x, y = centre * math.cos(bearing), centre * math.sin(bearing)
        target_x = -(radius + inner) / 2.0
        if _clears(x, y, target_x, 0.0, radius):
            return math.atan2(-y, target_x - x)
        touch = bearing + side * math.acos(radius / centre)
        return math.atan2(radius * math.sin(touch) - y, radius * math.cos(touch) - x)

    def headings_off_course(self, state: int) -> int:
        """How many heading sectors the robot's heading is from its cell's :meth:`course`
        (0 to 6)."""
        ring, sector, heading = self.parts(state)
        offset = (heading - self._course_sectors[ring * N_SECTORS + sector]) % N_HEADINGS
        return min(offset, N_HEADINGS - offset)

    def cells_to_region_a(self, state: int) -> int:
        """How many cells the robot's cell is from region "A": its ring plus the bearing
        sectors to the nearer "A" sector (0 in "A", at most ``n_rings - 1 + 5``)."""
        ring, sector, _ = self.parts(state)
        around = min(
            min(abs(sector - a), N_SECTORS - abs(sector - a)) for a in REGION_A_SECTORS
        )
        return ring + around

    def approach_outcome(self, state: int, previous: int | None = None) -> Outcome:
        """``approach``: reward 1 and the end when the robot's cell is region "A" (else
        ``approach_step_reward``), plus the shaping term of the step from ``previous`` (see
        ``approach_shaping``; none without ``previous``)."""
        reached = self.in_region_a(state)
        reward = 1.0 if reached else self.config.approach_step_reward
        if previous is not None:
            reward += self._shaping(
                self.config.approach_shaping,
                -self.cells_to_region_a(previous),
                0.0 if reached else -self.cells_to_region_a(state),
            )
            reward += self._shaping(
                self.config.approach_heading_shaping,
                -self.headings_off_course(previous),
                0.0 if reached else -self.headings_off_course(state),
            )
        return Outcome(reward, reached)

    def headings_to_goal(self, state: int) -> int:
        """How many heading sectors the robot's heading is from facing the goal (0 to 6)."""
        offset = (self.parts(state).heading - GOAL_HEADING) % N_HEADINGS
        return min(offset, N_HEADINGS - offset)

    def turn_outcome(self, state: int, previous: int | None = None) -> Outcome:
        """``turn``: reward 1 in "A" facing the goal; leaving "A" ends it with
        ``turn_failure_reward``; plus the shaping term of the step from ``previous``."""
        inside = self.in_region_a(state)
        aligned = inside and self.parts(state).heading == GOAL_HEADING
        reward = 1.0 if aligned else 0.0 if inside else self.config.turn_failure_reward
        if previous is not None:
            after = -self.headings_to_goal(state) if inside and not aligned else 0.0
            reward += self._shaping(
                self.config.turn_shaping, -self.headings_to_goal(previous), after
            )
        return Outcome(reward, aligned or not inside)

    def _shaping(self, weight: float, before: float, after: float) -> float:
        """The potential-based shaping term ``weight * (gamma * phi(s') - phi(s))``."""
        return weight * (self.config.shaping_gamma * after - before) if weight > 0.0 else 0.0

    def approach_goal_states(self) -> list[int]:
        """The goal states of ``approach`` (for SSPQL's planner): all of region "A"."""
        return self.region_a_states()

    @staticmethod
    def turn_goal_states() -> list[int]:
        """The goal states of ``turn`` as turn indices: "A" with heading sector 0."""
        return [offset * N_HEADINGS + GOAL_HEADING for offset in range(len(REGION_A_SECTORS))]

    def _check_state(self, state: int) -> None:
        if isinstance(state, bool) or not isinstance(state, int | np.integer):
            raise TypeError(f"state must be an int, got {type(state).__name__}")
        if not 0 <= state < self.n_states:
            raise ValueError(f"state must be in 0..{self.n_states - 1}, got {state}")


def _clears(x: float, y: float, to_x: float, to_y: float, radius: float) -> bool:
    """Whether the segment from (x, y) to (to_x, to_y) keeps at least ``radius`` from the
    origin."""
    dx, dy = to_x - x, to_y - y
    along = min(max(-(x * dx + y * dy) / (dx * dx + dy * dy), 0.0), 1.0)
    return math.hypot(x + along * dx, y + along * dy) >= radius


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
