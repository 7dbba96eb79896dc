"""The two hand-written sub-tasks of the paper: ``search`` and ``push`` (no learning).

``search`` turns in place until the perception has located box and goal; after each full
revolution without success it drives a short way forward (a box can hide the goal marker from
one spot) and turns again. ``push`` drives into the box towards the goal, steering so that
robot, box and goal stay in a line, until the estimated box is inside the goal area; then it
checks before it calls the push a success. While pushing, the box hides the goal marker, so the
goal's estimate is only as good as the odometry since it was last seen, and pushing drifts
the odometry most (wheel slip): in the simulator (8 seeds x 12 whole-task episodes) 39 of
the 65 pushes that believed the box in the goal had left it truly 0.2-0.6 m short or aside.
The check backs straight away from the box (a backward drive of the task's executor, so the
sonar guard watches behind) and, if the box still hides the goal, steps aside, until the camera
sees the goal again: the box counts as in the goal only if that fresh sighting says so;
otherwise the push fails and the task searches and approaches again. A long push is staged:
it stops part-way, checks the same way, and ends ``STAGED``, so that the rest of it starts
from a goal seen moments before rather than from odometry that has drifted over metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import Enum

import msgspec

from controller.task.frame import wrap_angle
from controller.task.perception import Estimate, Perception
from controller.task.primitives import Primitive, PrimitiveExecutor
from interfaces.messages import CmdVel, Odometry, SonarScan
from runtime.validation import check_positive, check_range

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
"""2.40 rad: headings turned by it one after another never repeat and spread evenly."""


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class SearchConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How ``search`` looks around."""

    turn_rate: float = 0.8
    """Yaw rate (rad/s) of the search turn; slow enough for the camera to catch blobs."""
    revolution: float = 2.0 * math.pi
    """Turned angle (rad) after which the robot moves before turning again."""
    relocalise: bool = True
    """Search again during ``approach`` whenever an estimate has grown less certain than
    ``relocalise_sigma`` (m), before the next primitive is chosen. Box and goal drift out of
    the camera's narrow view as the robot drives around the box, and every turn makes the
    remembered ones staler: without it (the paper's task) the estimated state matched the
    true one at 20% of approach steps in the simulator, and learning had mostly noise to
    learn from."""
    relocalise_sigma: float = 0.4
    bounded_look: bool = True
    """A relocalising look ends after one ``revolution`` even if an estimate is still less
    certain than ``located_sigma``; approach looks at most once per learning step; and beyond
    ``look_range`` (m) from the box, the box may be known less well in proportion to its
    distance before approach looks (``relocalise_sigma * distance / look_range``: the bearing
    sector the state takes from it is as certain as at ``look_range``). Far from the box the
    camera's range noise keeps its estimate from ever getting certain: in the simulator such
    looks went on for 600-1,700 ticks each, and looks one after another used up 25,000 of an
    episode's 30,000 ticks (the tick-limit episodes)."""
    look_range: float = 1.4
    move_near: float = 1.0
    """After a revolution that located neither, or not both, the search drives one forward
    step: towards the box's estimate while it is farther than this (m; the camera's range
    gets better as the box gets nearer); nearer, square to it (counter-clockwise round the
    box, so the goal it hides comes into view); with no box estimate, turned by the golden
    angle from the heading it has, so successive steps never head the same way. (Driving on
    along the heading a full revolution returns to, the robot met the same wall again and
    again: in the simulator one search went on for 27,000 ticks pinned against a wall, and one
    behind the box, the goal hidden, for 28,000.)"""

    glance: bool = True
    """A relocalising look turns straight to each estimate it needs (known less well than
    ``PerceptionConfig.located_sigma``, nearest bearing first), faces it for up to
    ``glance_dwell`` s or until it is located, then turns back: no revolution. An object with
    no estimate at all is searched for by the revolution. (Revolutions at ``turn_rate`` took
    20,000 of the 30,000 ticks of a first episode, whose learner starts from nothing.)"""
    glance_dwell: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "turn_rate",
            "revolution",
            "relocalise_sigma",
            "look_range",
            "move_near",
            "glance_dwell",
        ):
            check_positive(f"SearchConfig.{name}", getattr(self, name))


class SearchRule:
    """Turn in place until box and goal are located (``done``).

    Started with a heading to return to (:meth:`reset`), it turns back to that heading once
    both are located: a look around that leaves the robot facing as before (approach's
    relocalising, whose learner chose that heading); with ``bounded_look`` the look also ends
    (turning back) after one ``revolution``, located or not."""

    def __init__(self, executor: PrimitiveExecutor, config: SearchConfig | None = None) -> None:
        self.config = config or SearchConfig()
        self.executor = executor
        self.done = False
        self._turned = 0.0
        self._last_theta: float | None = None
        self._return_to: float | None = None
        self._returning = False
        self._step_next = False
        self._glances: list[str] | None = None
        """The objects a look still glances at (None: not yet chosen)."""
        self._facing = False
        self._facing_since: float | None = None
        """When the turn to the glanced-at object ended (None: still turning)."""
        self._sweep = True
        """Whether this search turns round (a search, or a look with nothing to glance at)."""

    def reset(self, return_to: float | None = None) -> None:
        """Start searching afresh; ``return_to``: the odometry heading (rad) to face again
        once done (None: stay facing where the search ended)."""
        self.done = False
        self._turned = 0.0
        self._last_theta = None
        self._return_to = return_to
        self._returning = False
        self._step_next = False
        self._glances = None
        self._facing = False

    def look_needed(self, odom: Odometry, perception: Perception) -> bool:
        """Whether approach should look around before its next step (``relocalise``): an
        object unseen or known less well than ``relocalise_sigma`` (m). With ``bounded_look``,
        only what a look from here could see: the box beyond ``look_range`` may be known less
        well in proportion to its distance from the robot (``odom``), and a goal the box hides
        from here (:meth:`Perception.goal_hidden`) is not looked for."""
        cfg = self.config
        if not cfg.relocalise:
            return False
        if not cfg.bounded_look:
            return perception.uncertain(cfg.relocalise_sigma)
        box, goal = perception.box, perception.goal
        if box is None or goal is None:
            return True
        scale = max(1.0, math.hypot(box.x - odom.x, box.y - odom.y) / cfg.look_range)
        if box.sigma > cfg.relocalise_sigma * scale:
            return True
        return goal.sigma > cfg.relocalise_sigma and not perception.goal_hidden(odom)

    def update(
        self, odom: Odometry, perception: Perception, sonar: SonarScan | None = None
    ) -> CmdVel:
        """The command for this tick; zero (and ``done``) once the perception has located both
        (and the robot has turned back, if asked to). ``sonar`` feeds the executor's guard
        while the robot moves between turns."""
        if self._returning or perception.located():
            return self._finish(odom, sonar)
        if not self.executor.done:
            return self.executor.update(odom, sonar)
        if self._glances is None:
            cfg = self.config
            glancing = self._return_to is not None and cfg.glance and cfg.bounded_look
            self._glances = self._glance_order(odom, perception) if glancing else []
            self._sweep = not self._glances
        if not self._sweep:
            return self._glance(odom, perception, sonar)
        if self._step_next:  # faced the way to move: one step
            self._step_next = False
            self.executor.start(Primitive.FORWARD, odom)
            return self.executor.update(odom, sonar)
        if self._last_theta is not None:
            self._turned += abs(wrap_angle(odom.theta - self._last_theta))
        self._last_theta = odom.theta
        if self._turned >= self.config.revolution:
            if self._return_to is not None and self.config.bounded_look:
                return self._finish(odom, sonar)  # a look around, not a search: it ends
            self._turned = 0.0
            self._last_theta = None
            self._step_next = True
            turn = wrap_angle(self._step_heading(odom, perception) - odom.theta)
            self.executor.start(Primitive.TURN_LEFT, odom, target=turn)
            return self.executor.update(odom, sonar)
        return CmdVel(linear=0.0, angular=self.config.turn_rate, tick=odom.tick, stamp=odom.stamp)

    def _glance_order(self, odom: Odometry, perception: Perception) -> list[str]:
        """The objects a look glances at, nearest bearing first; empty when one has no
        estimate (the revolution looks for it)."""
        located = perception.config.located_sigma
        estimates = {"box": perception.box, "goal": perception.goal}
        if any(estimate is None for estimate in estimates.values()):
            return []
        needed = [name for name, e in estimates.items() if e is not None and e.sigma > located]
        return sorted(needed, key=lambda name: abs(self._bearing(odom, estimates[name])))

    @staticmethod
    def _bearing(odom: Odometry, estimate: Estimate | None) -> float:
        assert estimate is not None
        heading = math.atan2(estimate.y - odom.y, estimate.x - odom.x)
        return wrap_angle(heading - odom.theta)

    def _glance(self, odom: Odometry, perception: Perception, sonar: SonarScan | None) -> CmdVel:
        """Turn to the next object of the glance, then face it until it is located or
        ``glance_dwell`` passes; after the last, turn back (done)."""
        assert self._glances
        name = self._glances[0]
        estimate = perception.box if name == "box" else perception.goal
        if not self._facing:
            self._facing = True
            self.executor.start(Primitive.TURN_LEFT, odom, target=self._bearing(odom, estimate))
            self._facing_since = None
            return self.executor.update(odom, sonar)
        if self._facing_since is None:  # the first tick after the turn: the dwell starts
            self._facing_since = odom.stamp
        located = estimate is not None and estimate.sigma <= perception.config.located_sigma
        if not located and odom.stamp - self._facing_since < self.config.glance_dwell:
            return CmdVel(linear=0.0, angular=0.0, tick=odom.tick, stamp=odom.stamp)
        self._glances.pop(0)
        self._facing = False
        if self._glances:
            return self._glance(odom, perception, sonar)
        return self._finish(odom, sonar)

    def _step_heading(self, odom: Odometry, perception: Perception) -> float:
        """The heading (rad, odometry frame) of the step after a fruitless revolution."""
        box = perception.box
        if box is None:
            return odom.theta + GOLDEN_ANGLE
        bearing = math.atan2(box.y - odom.y, box.x - odom.x)
        if math.hypot(box.x - odom.x, box.y - odom.y) > self.config.move_near:
            return bearing
        return bearing + 0.5 * math.pi  # round the box: past it, the goal it hides

    def _finish(self, odom: Odometry, sonar: SonarScan | None) -> CmdVel:
        """Located: turn back to the heading asked for, then done."""
        if self._return_to is not None and not self._returning:
            self._returning = True
            self.executor.start(
                Primitive.TURN_LEFT, odom, target=wrap_angle(self._return_to - odom.theta)
            )
        if self._returning and not self.executor.done:
            return self.executor.update(odom, sonar)
        self.done = True
        return CmdVel(linear=0.0, angular=0.0, tick=odom.tick, stamp=odom.stamp)


class PushOutcome(Enum):
    """Where a push stands."""

    RUNNING = "running"
    SUCCESS = "success"
    FAILED = "failed"
    STAGED = "staged"
    """A long push stopped part-way and sighted the goal again (``PushConfig.staged``): not
    a failure; the task approaches and turns from the fresh estimates and pushes on."""


class PushConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Speeds, gains and end conditions of ``push`` (SI units).

    The switches (``stop_on_*``, ``limit_to_expected``, ``require_fresh_goal``, ``staged``,
    ``sight_first``, ``line_up``; ``sidestep`` 0) are the robot's push changes; all off is the
    paper's push (``--task paper``, :mod:`controller.task.presets`), which stops only at the
    estimated goal, on losing the box or after ``time_limit``.
    """

    speed: float = 0.15
    """Forward speed (m/s) while pushing."""
    align_gain: float = 1.5
    """Heading offset per radian of robot-box versus box-goal misalignment."""
    max_offset: float = math.radians(20.0)
    """Largest heading offset (rad) the alignment correction asks for."""
    heading_gain: float = 2.5
    """Yaw rate per radian of heading error (1/s)."""
    max_angular: float = 0.8
    """Yaw-rate limit (rad/s)."""
    goal_tolerance: float = 0.1
    """Estimated box-to-goal distance (m) at which the push stops and checks (well inside the
    goal, since the estimate of a hidden goal drifts)."""
    check_distance: float = 0.6
    """Farthest the check backs away (m) to see the goal past the box; the push fails if the
    goal is still hidden then, or the drive stopped short (the search looks for it)."""
    check_tolerance: float = 0.15
    """Box-to-goal distance (m), with the goal freshly seen, that counts as the box in the
    goal: half the goal area's radius (0.3 m in the simulator), for the error of the fresh
    estimate. A box found farther out is pushed again. (In the simulator, 8 of 96 whole-task
    episodes ended believing the box in the goal when it was not with 0.3; with the push
    checks, which stop more pushes near the goal's edge, 4 of 32 with 0.25.)"""
    lost_distance: float = 0.8
    """Robot-to-box distance (m) beyond which the push has lost the box, once it is also
    ``lost_growth`` (m) farther than the nearest the robot came to it in this push: a push
    may begin at the edge of region "A", farther out, and first drives up to the box (with
    the distance alone, 38 of 402 pushes in the simulator failed as "box too far", many at
    their first tick)."""
    lost_growth: float = 0.1
    lost_angle: float = math.radians(70.0)
    """Bearing (rad) of the box off the robot's heading beyond which the push has lost it."""
    time_limit: float = 60.0
    """Seconds after which an unfinished push fails, checking or not."""
    stop_on_overshoot: bool = True
    """Stop and check when the estimated box-goal distance has grown by ``overshoot_margin``
    from the least it was during the push, once that least was within ``overshoot_range``:
    the box is passing the goal (pushed on, it ends against the far wall, where no push can
    bring it back). Farther out, such growth is the noise of the pushed box's estimate."""
    overshoot_margin: float = 0.08
    overshoot_range: float = 0.6
    stop_on_stall: bool = True
    """Stop and check when the perception says the robot is stalled (odometry moving, the
    sonars not: the box is against a wall or caught)."""
    limit_to_expected: bool = True
    """Stop and check after ``expected_time_factor`` times the time the push should take
    (robot-to-goal distance at its start over ``speed``) plus ``expected_time_slack``."""
    expected_time_factor: float = 2.0
    expected_time_slack: float = 4.0
    require_fresh_goal: bool = True
    """Push only towards a goal estimate known to ``fresh_goal_sigma`` (m): pushing hides the
    goal, so the push steers by the estimate it starts with (0.6 m off at 2 m is a push 17
    degrees astray). A staler one fails the push at once (the task searches, which sights
    both again, then approaches and turns). With ``sight_first`` the push first sights the
    goal, so this bounds what the sighting must reach: 0.35 m (seeds 0-15: no box left by a
    wall and 3 episodes at the tick limit, against 2 and 5 with 0.6, for 27% more ticks per
    episode, median). Not as tight as the search's own 0.2 m: the task then went round
    search-approach-turn up to 17 times per episode."""
    fresh_goal_sigma: float = 0.35
    staged: bool = True
    """A push that starts with the estimated box farther than ``stage_beyond`` (m) from the
    goal stops when it is ``stage_distance`` (m) from it and checks, and the check's sighting
    ends the push as ``STAGED``: the task then approaches, turns and pushes the rest from fresh
    estimates. Over a long push the odometry's heading drifts while the box hides the goal:
    in the simulator (seeds 0-3) pushes begun 1.5 m out or farther got the box in 19 times of
    52 (the goal's estimate 0.28 m off at their end, median), those begun nearer 22 of 29."""
    stage_beyond: float = 1.4
    stage_distance: float = 0.9
    sight_first: bool = True
    """A push whose goal estimate is less certain than ``sight_sigma`` (m) first sights the
    goal past the box (backs away, steps aside, faces the goal: the check's moves), then
    lines up and pushes. The turn before a push leaves the goal hidden behind the box and
    known to 0.2-0.6 m; a push steered by such an estimate stopped at the wrong spot or
    passed the goal (in the simulator, seeds 0-7, 48 of 144 pushes)."""
    sight_sigma: float = 0.25
    line_up: bool = True
    """A push that begins with robot, box and goal more than ``line_up_angle`` (rad) out of
    line first drives to ``line_up_distance`` (m) behind the box on the box-goal line and
    faces the box. ``turn`` ends with the robot anywhere in region "A" facing the goal, up
    to 0.4 m beside that line; from there a push meets the box at an angle and, over the
    metre or less a staged push has left, has no room to swing behind it: in the simulator
    (seeds 0-2) 10 of the 18 final pushes that failed overshot, most begun 0.3 m aside."""
    line_up_angle: float = math.radians(15.0)
    line_up_distance: float = 0.45
    line_up_limit: float = math.radians(80.0)
    """With ``line_up``, a push that begins more than this (rad) out of line is refused: the
    robot is beside the box or past it (on the goal's side, by its estimates) and the way to
    the spot behind the box runs through the box. Lining up from there pushed the box away
    from the goal and into a wall (in the simulator, unseen seed 405)."""
    sidestep: float = 0.6
    """When backing away has not shown the goal, the check steps aside, to this far (m)
    beside the box-goal line and ``sidestep_behind`` (m) behind the box, and faces the goal:
    straight behind the box, the line of sight to the goal stays blocked however far the
    robot backs. The sighting before a push (``sight_first``) is this step alone. 0 turns
    it off."""
    sidestep_behind: float = 0.5

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if name == "sidestep":
                check_range("PushConfig.sidestep", value, 0.0, 2.0)
            elif not isinstance(value, bool):
                check_positive(f"PushConfig.{name}", value)
        if self.stage_distance >= self.stage_beyond:
            raise ValueError(
                f"PushConfig.stage_distance ({self.stage_distance}) must be less than "
                f"stage_beyond ({self.stage_beyond})"
            )


class PushRule:
    """Drive the box into the goal along the box-goal line; ``outcome`` says how it went.

    ``executor`` (the task's) backs away for the check."""

    def __init__(self, executor: PrimitiveExecutor, config: PushConfig | None = None) -> None:
        self.config = config or PushConfig()
        self.executor = executor
        self.outcome = PushOutcome.RUNNING
        self.reason = ""
        """Why the push ended (for logs and the controller's state)."""
        self.stopped = ""
        """Why the push stopped driving and checked ("" while driving or never checked)."""
        self.refused = False
        """Whether the push failed without driving into the box (a goal estimate too stale)."""
        self._t0: float | None = None
        self._deadline = math.inf
        self._closest = math.inf
        self._nearest_box = math.inf
        """Least robot-to-box distance (m) of this push."""
        self._checking_since: float | None = None
        """When the check's backward drive began (s; None: not checking)."""
        self._stage_at = 0.0
        """Estimated box-goal distance (m) at which this push stops part-way (0: it does not)."""
        self._moves: list[tuple[Primitive, _Target]] = []
        """Set-piece moves still to run: the sighting and line-up before the push, or the
        check's step aside once backing away has not shown the goal."""
        self._lining_up = False
        """Whether the line-up's moves run before the drive."""
        self._sighting_since: float | None = None
        """When the sighting before the push began (s; None: not sighting)."""

    def reset(self) -> None:
        """Begin a new push."""
        self.outcome = PushOutcome.RUNNING
        self.reason = ""
        self.stopped = ""
        self.refused = False
        self._t0 = None
        self._deadline = math.inf
        self._closest = math.inf
        self._nearest_box = math.inf
        self._checking_since = None
        self._stage_at = 0.0
        self._moves = []
        self._lining_up = False
        self._sighting_since = None

    def _end(self, outcome: PushOutcome, reason: str, odom: Odometry) -> CmdVel:
        self.outcome, self.reason = outcome, reason
        self.executor.stop()  # a check's, sighting's or line-up's move, if one still runs
        self._checking_since = self._sighting_since = None
        self._lining_up, self._moves = False, []
        return CmdVel(linear=0.0, angular=0.0, tick=odom.tick, stamp=odom.stamp)

    def _begin(self, odom: Odometry, box: Estimate, goal: Estimate) -> str:
        """Start the push's clocks, and its sighting or its plan; the reason it must not
        start ("" if it may)."""
        cfg = self.config
        self._t0 = odom.stamp
        if cfg.sight_first and goal.sigma > cfg.sight_sigma:
            self._sighting_since = odom.stamp
            self._moves = self._sidestep_moves(odom, box, goal)
            return ""
        return self._plan(odom, box, goal)

    def _plan(self, odom: Odometry, box: Estimate, goal: Estimate) -> str:
        """Decide the push from the estimates it starts with: refuse a stale goal, stage a
        long push, line up an oblique one; the reason it must not start ("" if it may)."""
        cfg = self.config
        self._start_drive(odom, goal)
        if cfg.require_fresh_goal and goal.sigma > cfg.fresh_goal_sigma:
            return f"goal estimate too stale to push (known to {goal.sigma:.2f} m)"
        if cfg.staged and math.hypot(goal.x - box.x, goal.y - box.y) > cfg.stage_beyond:
            self._stage_at = cfg.stage_distance
        to_box = math.atan2(box.y - odom.y, box.x - odom.x)
        box_to_goal = math.atan2(goal.y - box.y, goal.x - box.x)
        out_of_line = abs(wrap_angle(to_box - box_to_goal))
        if cfg.line_up and out_of_line > cfg.line_up_limit:
            return f"robot not behind the box ({math.degrees(out_of_line):.0f} degrees out of line)"
        if cfg.line_up and out_of_line > cfg.line_up_angle:
            self._moves = _line_up_moves(box, box_to_goal, cfg.line_up_distance)
            self._lining_up = True
        return ""

    def _start_drive(self, odom: Odometry, goal: Estimate) -> None:
        """Set the deadline of the drive into the box, from its start (``limit_to_expected``)."""
        cfg = self.config
        if cfg.limit_to_expected:
            expected = math.hypot(goal.x - odom.x, goal.y - odom.y) / cfg.speed
            self._deadline = (
                odom.stamp + cfg.expected_time_factor * expected + cfg.expected_time_slack
            )

    def _stop_reason(self, odom: Odometry, perception: Perception, distance: float) -> str:
        """Why the drive should stop and check now ("" to drive on)."""
        cfg = self.config
        if distance <= cfg.goal_tolerance:
            return "at the estimated goal"
        if distance <= self._stage_at:
            return "stage"
        if (
            cfg.stop_on_overshoot
            and self._closest <= cfg.overshoot_range
            and distance > self._closest + cfg.overshoot_margin
        ):
            return "overshoot"
        if cfg.stop_on_stall and perception.stalled:
            return "stalled"
        if odom.stamp >= self._deadline:
            return "longer than expected"
        return ""

    def update(
        self, odom: Odometry, perception: Perception, sonar: SonarScan | None = None
    ) -> CmdVel:
        """The command for this tick; zero once ``outcome`` is no longer RUNNING. ``sonar``
        feeds the guard of the check's drive."""
        cfg = self.config
        box, goal = perception.box, perception.goal
        if self.outcome is not PushOutcome.RUNNING:
            return self._end(self.outcome, self.reason, odom)
        if box is None or goal is None:
            return self._end(PushOutcome.FAILED, "box or goal unknown", odom)
        if self._t0 is None:
            refused = self._begin(odom, box, goal)
            if refused:
                self.refused = True
                return self._end(PushOutcome.FAILED, refused, odom)
        elif odom.stamp - self._t0 >= cfg.time_limit:
            return self._end(PushOutcome.FAILED, "time limit", odom)
        if self._checking_since is not None:
            return self._check(self._checking_since, odom, box, goal, sonar)
        if self._sighting_since is not None:
            moving = None
            if goal.stamp <= self._sighting_since:  # not seen yet: move on
                moving = self._next_move(odom, box, goal, sonar)
            if moving is not None:
                return moving
            self.executor.stop()
            self._sighting_since, self._moves = None, []
            refused = self._plan(odom, box, goal)
            if refused:
                self.refused = True
                return self._end(PushOutcome.FAILED, refused, odom)
        if self._lining_up:
            moving = self._next_move(odom, box, goal, sonar)
            if moving is not None:
                return moving
            self._lining_up = False
            self._start_drive(odom, goal)
        distance = math.hypot(goal.x - box.x, goal.y - box.y)
        stop = self._stop_reason(odom, perception, distance)
        self._closest = min(self._closest, distance)
        if stop:
            self.stopped = stop
            self._checking_since = odom.stamp
            self._moves = self._sidestep_moves(odom, box, goal)
            self.executor.start(Primitive.BACKWARD, odom, target=-cfg.check_distance)
            return self._check(odom.stamp, odom, box, goal, sonar)
        to_box = math.atan2(box.y - odom.y, box.x - odom.x)
        box_to_goal = math.atan2(goal.y - box.y, goal.x - box.x)
        to_box_distance = math.hypot(box.x - odom.x, box.y - odom.y)
        self._nearest_box = min(self._nearest_box, to_box_distance)
        if to_box_distance > max(cfg.lost_distance, self._nearest_box + cfg.lost_growth):
            return self._end(PushOutcome.FAILED, "box too far", odom)
        if abs(wrap_angle(to_box - odom.theta)) > cfg.lost_angle:
            return self._end(PushOutcome.FAILED, "box off to the side", odom)
        # Push towards the box, over-steering past it so the robot swings back behind the
        # box-goal line: the box then moves along that line (SPEC "push" rule).
        offset = _clamp(cfg.align_gain * wrap_angle(to_box - box_to_goal), cfg.max_offset)
        error = wrap_angle(to_box + offset - odom.theta)
        angular = _clamp(cfg.heading_gain * error, cfg.max_angular)
        linear = cfg.speed * max(0.0, math.cos(error))
        return CmdVel(linear=linear, angular=angular, tick=odom.tick, stamp=odom.stamp)

    def _sidestep_moves(
        self, odom: Odometry, box: Estimate, goal: Estimate
    ) -> list[tuple[Primitive, _Target]]:
        """The step aside: to the point ``sidestep`` metres beside the box-goal line and
        ``sidestep_behind`` behind the box, on the side the robot is on (left if on the line),
        then facing the goal's estimate (the point fixed in odometry when planned; the moves
        end at the goal's first sighting). Planned from estimates a few tenths off, the spot
        is sometimes still behind the box: a step twice as far on failing was tried and did
        no better (seeds 0-7: 69% of driven pushes in, against 72%)."""
        cfg = self.config
        if cfg.sidestep <= 0.0:
            return []
        ux, uy = goal.x - box.x, goal.y - box.y
        length = math.hypot(ux, uy) or 1.0
        ux, uy = ux / length, uy / length
        cross = ux * (odom.y - box.y) - uy * (odom.x - box.x)
        side = math.copysign(cfg.sidestep, cross if cross != 0.0 else 1.0)
        px = box.x - cfg.sidestep_behind * ux - side * uy
        py = box.y - cfg.sidestep_behind * uy + side * ux
        return [*_drive_to(px, py), (Primitive.TURN_LEFT, _face_goal)]

    def _next_move(
        self, odom: Odometry, box: Estimate, goal: Estimate, sonar: SonarScan | None
    ) -> CmdVel | None:
        """The command of the running set-piece move, starting the next when one ends; None
        once all have run."""
        command = self.executor.update(odom, sonar)
        if not self.executor.done:
            return command
        if not self._moves:
            return None
        primitive, target = self._moves.pop(0)
        self.executor.start(primitive, odom, target=target(odom, box, goal))
        return self.executor.update(odom, sonar)

    def _check(
        self, since: float, odom: Odometry, box: Estimate, goal: Estimate, sonar: SonarScan | None
    ) -> CmdVel:
        """Back straight away from the box, then step aside, until the goal is seen again;
        then decide (a stage ends ``STAGED`` unless the box is already in the goal)."""
        staged = self.stopped == "stage"
        if goal.stamp > since:  # corrected by a sighting since the check began
            distance = math.hypot(goal.x - box.x, goal.y - box.y)
            if distance <= self.config.check_tolerance:
                return self._end(PushOutcome.SUCCESS, "box in goal (goal seen again)", odom)
            return self._end(
                PushOutcome.STAGED if staged else PushOutcome.FAILED,
                f"box {distance:.2f} m from the goal seen again",
                odom,
            )
        command = self._next_move(odom, box, goal, sonar)
        if command is None:
            stopped = "stopped short" if self.executor.timed_out else "backed away"
            if self.config.sidestep > 0.0:
                stopped += ", stepped aside"
            return self._end(
                PushOutcome.STAGED if staged else PushOutcome.FAILED,
                f"goal still hidden ({stopped})",
                odom,
            )
        return command


_Target = Callable[[Odometry, Estimate, Estimate], float]
"""A set-piece move's signed target (m or rad, as :meth:`PrimitiveExecutor.start` takes it),
computed from the odometry and the box and goal estimates when the move starts."""


def _bearing(odom: Odometry, x: float, y: float) -> float:
    """The turn (rad) that faces the robot towards the point (x, y)."""
    return wrap_angle(math.atan2(y - odom.y, x - odom.x) - odom.theta)


def _face_goal(odom: Odometry, _box: Estimate, goal: Estimate) -> float:
    return _bearing(odom, goal.x, goal.y)


def _face_box(odom: Odometry, box: Estimate, _goal: Estimate) -> float:
    return _bearing(odom, box.x, box.y)


def _drive_to(px: float, py: float) -> list[tuple[Primitive, _Target]]:
    """Turn towards the point (px, py) (odometry frame) and drive to it."""
    return [
        (Primitive.TURN_LEFT, lambda odom, _box, _goal: _bearing(odom, px, py)),
        (Primitive.FORWARD, lambda odom, _box, _goal: math.hypot(px - odom.x, py - odom.y)),
    ]


def _line_up_moves(
    box: Estimate, box_to_goal: float, behind: float
) -> list[tuple[Primitive, _Target]]:
    """Drive to the point ``behind`` metres behind the box on the box-goal line and face the
    box (the point fixed in odometry when planned)."""
    px = box.x - behind * math.cos(box_to_goal)
    py = box.y - behind * math.sin(box_to_goal)
    return [*_drive_to(px, py), (Primitive.TURN_LEFT, _face_box)]
