"""The 2D box-pushing world: a walled room, a pushable box, a goal area and a noisy robot.

World frame: room corner at the origin, x right, y up, theta counter-clockwise (SI units).

Where the uncertainty of the paper (SPEC section 2, "Uncertainty") comes from here:

- **Asymmetric actuator** (:class:`ActuatorBias`): the real wheels differ from the nominal
  drive model (wheel diameters, wheelbase), so the body turns more one way than the other,
  falls short on forward moves and curves slightly while driving straight. The wheel
  encoders cannot see this, so a motion closed on odometry comes out biased in truth.
- **Wheel slip** (:class:`WheelSlip`): multiplicative noise on the executed linear and angular
  speed, correlated from tick to tick (a first-order autoregressive process), so one motion
  primitive's error does not average away over its ticks.
- **Uneven floor** (:class:`FloorPatch`): rectangles where slip is larger and the heading is
  kicked while the wheels turn.
- **Odometry drift**: :meth:`World.odometry` integrates the wheel-encoder motion (the command
  after speed saturation, before bias and slip) from the true pose at reset, so it drifts from
  the truth; it keeps counting while the robot is blocked (the wheels slip on the floor).
- **Box friction** (:class:`BoxFriction`): a pushed box moves by a noisy amount along the push,
  sideways, and rotates when pushed off-centre.

:meth:`World.step` is pure-Python float math (tens of thousands of ticks per second).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec

from interfaces.messages import Odometry, SimTruth
from runtime.validation import check_positive, check_range
from sim.geometry import Square, disc_square_contact, wrap_angle
from sim.noise import NormalStream


@dataclass(frozen=True, slots=True)
class Pose:
    """A planar pose: position (m) and heading ``theta`` (rad, counter-clockwise)."""

    x: float
    y: float
    theta: float


class ActuatorBias(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Fixed ratios of executed to commanded motion, invisible to the wheel encoders.

    The defaults make turns to the left (counter-clockwise) 5% larger than commanded, turns
    to the right as commanded, forward moves 3% short, and add a yaw drift of ``yaw_drift``
    radians per metre driven (positive: the robot curves left).
    """

    turn_gain_ccw: float = 1.05
    turn_gain_cw: float = 1.0
    forward_gain: float = 0.97
    backward_gain: float = 1.0
    yaw_drift: float = 0.05

    def __post_init__(self) -> None:
        for name in ("turn_gain_ccw", "turn_gain_cw", "forward_gain", "backward_gain"):
            check_range(f"ActuatorBias.{name}", getattr(self, name), 0.5, 1.5)
        check_range("ActuatorBias.yaw_drift", self.yaw_drift, -1.0, 1.0)


class WheelSlip(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Multiplicative speed noise: executed = biased command * (1 + slip), slip ~ AR(1).

    ``linear_std`` and ``angular_std`` are the stationary standard deviations (relative);
    ``correlation`` is the tick-to-tick coefficient in [0, 1) (0: independent ticks).
    """

    linear_std: float = 0.05
    angular_std: float = 0.08
    correlation: float = 0.8

    def __post_init__(self) -> None:
        check_range("WheelSlip.linear_std", self.linear_std, 0.0, 0.5)
        check_range("WheelSlip.angular_std", self.angular_std, 0.0, 0.5)
        check_range("WheelSlip.correlation", self.correlation, 0.0, 1.0, high_open=True)


class FloorPatch(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A rectangle of uneven floor (m, world frame) with extra noise while the robot is on it.

    ``slip_std``: extra relative speed noise, independent each tick; ``yaw_std``: a random yaw
    rate (rad/s) added each tick while the wheels turn.
    """

    x_min: float
    y_min: float
    x_max: float
    y_max: float
    slip_std: float = 0.1
    yaw_std: float = 0.2

    def __post_init__(self) -> None:
        for name in ("x_min", "y_min", "x_max", "y_max"):
            check_range(f"FloorPatch.{name}", getattr(self, name))
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError(
                f"FloorPatch must have x_min < x_max and y_min < y_max, got "
                f"x [{self.x_min}, {self.x_max}], y [{self.y_min}, {self.y_max}]"
            )
        check_range("FloorPatch.slip_std", self.slip_std, 0.0, 0.5)
        check_range("FloorPatch.yaw_std", self.yaw_std, 0.0, 2.0)

    def contains(self, x: float, y: float) -> bool:
        """Whether the point (x, y) lies on this patch."""
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max


class BoxFriction(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How a pushed box moves, per metre the robot's disc penetrates it.

    Along the push it moves ``1 + N(0, along_std)`` times the penetration (less: the robot is
    held back; more: the box slides ahead); sideways ``N(0, lateral_std)`` times it; it turns
    by ``rotation_gain * lever / (side/2)**2`` rad per metre pushed (lever: the signed offset of
    the contact point from the line of push through the centre, m) plus ``N(0, rotation_std)``
    rad per metre.
    """

    along_std: float = 0.2
    lateral_std: float = 0.1
    rotation_gain: float = 0.3
    rotation_std: float = 0.3

    def __post_init__(self) -> None:
        check_range("BoxFriction.along_std", self.along_std, 0.0, 1.0)
        check_range("BoxFriction.lateral_std", self.lateral_std, 0.0, 1.0)
        check_range("BoxFriction.rotation_gain", self.rotation_gain, 0.0, 2.0)
        check_range("BoxFriction.rotation_std", self.rotation_std, 0.0, 5.0)


DEFAULT_FLOOR_PATCHES = (
    FloorPatch(0.8, 0.4, 1.8, 1.2),
    FloorPatch(2.5, 2.6, 3.4, 3.5),
    FloorPatch(1.2, 1.7, 1.7, 2.3),
)
"""Uneven floor of the default room: one patch on the approach from scenario "a", one just
behind the box (region "A", where the turn sub-task happens) and one in a free corner."""


class WorldConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The room, the objects in it, the robot's drive and every noise source (SI units).

    Defaults are the project's scenario: a 5 x 4 m room, a 0.3 m box, a goal of radius 0.3 m
    at (4, 2) marked by a 0.4 m wide coloured cylinder, a robot of radius 0.18 m and a 0.1 s
    control period. ``max_linear`` / ``max_angular`` are the drive's speed saturation.
    """

    room_width: float = 5.0
    room_height: float = 4.0
    box_side: float = 0.3
    goal: tuple[float, float] = (4.0, 2.0)
    goal_radius: float = 0.3
    goal_marker_width: float = 0.4
    robot_radius: float = 0.18
    dt: float = 0.1
    max_linear: float = 0.5
    max_angular: float = 2.0
    actuator: ActuatorBias = ActuatorBias()
    slip: WheelSlip = WheelSlip()
    floor_patches: tuple[FloorPatch, ...] = DEFAULT_FLOOR_PATCHES
    box_friction: BoxFriction = BoxFriction()

    def __post_init__(self) -> None:
        for name in (
            "room_width",
            "room_height",
            "box_side",
            "goal_radius",
            "goal_marker_width",
            "robot_radius",
            "max_linear",
            "max_angular",
        ):
            check_positive(f"WorldConfig.{name}", getattr(self, name))
        check_range("WorldConfig.dt", self.dt, 0.0, 1.0, low_open=True)
        smallest = min(self.room_width, self.room_height)
        if 2.0 * self.robot_radius >= smallest or self.box_side * math.sqrt(2.0) >= smallest:
            raise ValueError(
                f"WorldConfig: robot (radius {self.robot_radius}) and box (side "
                f"{self.box_side}) must fit in the {self.room_width} x {self.room_height} room"
            )
        check_range("WorldConfig.goal[0]", self.goal[0], 0.0, self.room_width)
        check_range("WorldConfig.goal[1]", self.goal[1], 0.0, self.room_height)
        for i, patch in enumerate(self.floor_patches):
            inside = patch.x_min >= 0.0 and patch.y_min >= 0.0
            if not (inside and patch.x_max <= self.room_width and patch.y_max <= self.room_height):
                raise ValueError(f"WorldConfig.floor_patches[{i}] lies outside the room")


@dataclass(frozen=True, slots=True)
class Scenario:
    """Initial poses of one experiment: robot and box (true poses), goal centre (m)."""

    robot: Pose
    box: Pose
    goal: tuple[float, float]


SCENARIOS: dict[str, Scenario] = {
    "a": Scenario(robot=Pose(2.9, 2.6, math.pi / 2), box=Pose(2.0, 2.0, 0.0), goal=(4.0, 2.0)),
    "b": Scenario(robot=Pose(1.3, 3.2, 0.0), box=Pose(2.0, 2.0, 0.0), goal=(4.0, 2.0)),
}
"""The two initial configurations of the approach sub-task (the paper's Fig. 7): in "a" the
robot stands between box and goal, off their line, facing away from the region behind the
box; in "b" it stands behind-left of the box in the outer ring, facing along the box-goal
direction."""


class World:
    """The simulated room: true robot and box poses, advanced one control period per step.

    Call :meth:`reset` before anything else. All randomness comes from ``seed`` (or the seed
    given to :meth:`reset`): the same seed and commands give the same trajectory.
    """

    def __init__(self, config: WorldConfig | None = None, *, seed: int | None = None) -> None:
        if config is not None and not isinstance(config, WorldConfig):
            raise TypeError(f"config must be a WorldConfig, got {type(config).__name__}")
        self._config = config or WorldConfig()
        self._normal = NormalStream(seed)
        self._ready = False
        # True poses (m, rad), odometry pose and encoder velocities, slip state.
        self._rx = self._ry = self._rth = 0.0
        self._bx = self._by = self._bth = 0.0
        self._ox = self._oy = self._oth = 0.0
        self._ov = self._ow = 0.0
        self._slip_v = self._slip_w = 0.0
        self._goal = self._config.goal
        self._tick = 0
        # Longest move per collision substep: keeps the robot from tunnelling into the box.
        self._max_substep = 0.25 * min(self._config.robot_radius, self._config.box_side)
        cfg = self._config
        r = cfg.robot_radius
        self._x_max, self._y_max = cfg.room_width - r, cfg.room_height - r
        # Centres farther apart than this (m, squared) cannot touch: the disc's radius plus the
        # square's half-diagonal, and a margin far above rounding.
        self._apart2 = (r + 0.5 * cfg.box_side * math.sqrt(2.0) + 1e-6) ** 2
        rho = cfg.slip.correlation
        innovation = math.sqrt(1.0 - rho * rho)
        self._slip_v_scale = innovation * cfg.slip.linear_std
        self._slip_w_scale = innovation * cfg.slip.angular_std
        # Caches of what the sensors read several times a tick (None: to be rebuilt).
        self._square: Square | None = None
        self._pose: Pose | None = None
        self._patch_at: tuple[float, float, FloorPatch | None] | None = None

    @property
    def config(self) -> WorldConfig:
        """The configuration this world was built with."""
        return self._config

    def reset(
        self,
        *,
        robot: Pose,
        box: Pose,
        goal: tuple[float, float] | None = None,
        seed: int | None = None,
    ) -> None:
        """Place robot, box and goal (default: the config's goal) and restart time at 0.

        ``seed`` re-seeds the noise. Raises ``ValueError`` for a pose outside the room or a
        robot overlapping the box. Odometry restarts equal to the true robot pose.
        """
        cfg = self._config
        for name, pose in (("robot", robot), ("box", box)):
            if not isinstance(pose, Pose):
                raise TypeError(f"{name} must be a Pose, got {type(pose).__name__}")
            for field in ("x", "y", "theta"):
                check_range(f"{name}.{field}", getattr(pose, field))
        r = cfg.robot_radius
        if not (r <= robot.x <= cfg.room_width - r and r <= robot.y <= cfg.room_height - r):
            raise ValueError(f"robot {robot} (radius {r}) is not inside the room")
        box_square = Square.at(box.x, box.y, box.theta, cfg.box_side)
        if any(
            not (0.0 <= x <= cfg.room_width and 0.0 <= y <= cfg.room_height)
            for x, y in box_square.corners()
        ):
            raise ValueError(f"box {box} (side {cfg.box_side}) is not inside the room")
        if disc_square_contact(robot.x, robot.y, r, box_square) is not None:
            raise ValueError(f"robot {robot} overlaps box {box}")
        goal = cfg.goal if goal is None else (float(goal[0]), float(goal[1]))
        check_range("goal[0]", goal[0], 0.0, cfg.room_width)
        check_range("goal[1]", goal[1], 0.0, cfg.room_height)
        if seed is not None:
            self._normal = NormalStream(seed)
        self._rx, self._ry, self._rth = robot.x, robot.y, wrap_angle(robot.theta)
        self._bx, self._by, self._bth = box.x, box.y, wrap_angle(box.theta)
        self._square = self._pose = None
        self._ox, self._oy, self._oth = self._rx, self._ry, self._rth
        self._ov = self._ow = 0.0
        self._slip_v = self._slip_w = 0.0
        self._goal = goal
        self._tick = 0
        self._ready = True

    def step(self, linear: float, angular: float) -> None:
        """Drive with ``linear`` (m/s) and ``angular`` (rad/s) for one period ``dt``.

        Speeds saturate at the config's limits; the robot stops at walls and pushes the box.
        """
        self._pose = None
        if not self._ready:
            raise RuntimeError("World.step called before World.reset")
        if not (math.isfinite(linear) and math.isfinite(angular)):
            raise ValueError(f"step needs finite speeds, got linear={linear}, angular={angular}")
        cfg = self._config
        dt = cfg.dt
        v = min(max(linear, -cfg.max_linear), cfg.max_linear)
        w = min(max(angular, -cfg.max_angular), cfg.max_angular)
        self._integrate_odometry(v, w, dt)
        v_true, w_true = self._executed_speeds(v, w)
        substeps = 1 + int(abs(v_true) * dt / self._max_substep)
        h = dt / substeps
        for _ in range(substeps):
            heading = self._rth + 0.5 * w_true * h
            self._rx += v_true * h * math.cos(heading)
            self._ry += v_true * h * math.sin(heading)
            self._rth = wrap_angle(self._rth + w_true * h)
            self._keep_robot_in_room()
            square = self._square or self._box_square()
            dx, dy = self._rx - square.x, self._ry - square.y
            if dx * dx + dy * dy <= self._apart2:  # else disc and box are surely apart
                self._push_box()
        self._tick += 1

    def _integrate_odometry(self, v: float, w: float, dt: float) -> None:
        """Dead-reckon the encoder motion (the saturated command) in the odometry frame."""
        heading = self._oth + 0.5 * w * dt
        self._ox += v * dt * math.cos(heading)
        self._oy += v * dt * math.sin(heading)
        self._oth = wrap_angle(self._oth + w * dt)
        self._ov, self._ow = v, w

    def _executed_speeds(self, v: float, w: float) -> tuple[float, float]:
        """True body speeds for the encoder speeds (v, w): bias, slip and uneven floor."""
        cfg = self._config
        bias = cfg.actuator
        v_b = v * (bias.forward_gain if v >= 0.0 else bias.backward_gain)
        w_b = w * (bias.turn_gain_ccw if w >= 0.0 else bias.turn_gain_cw) + bias.yaw_drift * v_b
        rho = cfg.slip.correlation
        self._slip_v = rho * self._slip_v + self._slip_v_scale * self._normal()
        self._slip_w = rho * self._slip_w + self._slip_w_scale * self._normal()
        v_true = v_b * (1.0 + self._slip_v)
        w_true = w_b * (1.0 + self._slip_w)
        if v_b != 0.0 or w_b != 0.0:
            patch = self._patch()
            if patch is not None:
                v_true *= 1.0 + patch.slip_std * self._normal()
                w_true = w_true * (1.0 + patch.slip_std * self._normal())
                w_true += patch.yaw_std * self._normal()
        return v_true, w_true

    def _patch(self) -> FloorPatch | None:
        """The floor patch under the robot (the first that holds it), kept while the robot
        stays where it was (turning in place); its position compares exactly (never 0)."""
        x, y = self._rx, self._ry
        if self._patch_at is None or self._patch_at[0] != x or self._patch_at[1] != y:
            found = next((p for p in self._config.floor_patches if p.contains(x, y)), None)
            self._patch_at = (x, y, found)
        return self._patch_at[2]

    def _keep_robot_in_room(self) -> None:
        """Stop the robot's disc at the walls (it slides along them)."""
        r = self._config.robot_radius
        self._rx = min(max(self._rx, r), self._x_max)
        self._ry = min(max(self._ry, r), self._y_max)

    def _push_box(self) -> None:
        """Move the box out of the robot's disc (with friction noise), then the robot out of
        whatever overlap is left when the box is held back or stopped by a wall."""
        cfg = self._config
        contact = disc_square_contact(self._rx, self._ry, cfg.robot_radius, self._box_square())
        if contact is None:
            return
        friction = cfg.box_friction
        normal = self._normal
        along = contact.depth * max(0.0, 1.0 + friction.along_std * normal())
        lateral = contact.depth * friction.lateral_std * normal()
        ux, uy = -contact.nx, -contact.ny  # push direction: from the robot into the box
        lever = (contact.px - self._bx) * uy - (contact.py - self._by) * ux
        half = 0.5 * cfg.box_side
        turn = friction.rotation_gain * lever * along / (half * half)
        self._bx += ux * along - uy * lateral
        self._by += uy * along + ux * lateral
        self._bth = wrap_angle(self._bth + turn + friction.rotation_std * along * normal())
        self._square = None
        self._keep_box_in_room()
        contact = disc_square_contact(self._rx, self._ry, cfg.robot_radius, self._box_square())
        if contact is not None:
            self._rx += contact.nx * contact.depth
            self._ry += contact.ny * contact.depth
            self._keep_robot_in_room()

    def _keep_box_in_room(self) -> None:
        """Shift the box back inside when a corner went through a wall (the wall stops it)."""
        cfg = self._config
        corners = self._box_square().corners()
        xs = [x for x, _ in corners]
        ys = [y for _, y in corners]
        self._bx += max(0.0, -min(xs)) + min(0.0, cfg.room_width - max(xs))
        self._by += max(0.0, -min(ys)) + min(0.0, cfg.room_height - max(ys))
        self._square = None

    def _box_square(self) -> Square:
        """The box's square, built once per box pose (the sensors read it every tick)."""
        if self._square is None:
            self._square = Square.at(self._bx, self._by, self._bth, self._config.box_side)
        return self._square

    @property
    def robot(self) -> Pose:
        """True robot pose (world frame)."""
        self._require_reset()
        if self._pose is None:
            self._pose = Pose(self._rx, self._ry, self._rth)
        return self._pose

    @property
    def box(self) -> Pose:
        """True box pose (world frame): centre and rotation of the square."""
        self._require_reset()
        return Pose(self._bx, self._by, self._bth)

    @property
    def box_square(self) -> Square:
        """The box as a :class:`~sim.geometry.Square`, for ray casting and contacts."""
        self._require_reset()
        return self._box_square()

    @property
    def goal(self) -> tuple[float, float]:
        """Goal area centre (m, world frame)."""
        return self._goal

    @property
    def time(self) -> float:
        """Simulated time (s) since reset."""
        return self._tick * self._config.dt

    @property
    def tick(self) -> int:
        """Control periods stepped since reset."""
        return self._tick

    def box_in_goal(self) -> bool:
        """Whether the box centre lies within the goal radius."""
        self._require_reset()
        return math.hypot(self._bx - self._goal[0], self._by - self._goal[1]) <= (
            self._config.goal_radius
        )

    def odometry(self) -> Odometry:
        """The base's dead reckoning: equal to the true pose at reset, then drifting."""
        self._require_reset()
        return Odometry(
            x=self._ox,
            y=self._oy,
            theta=self._oth,
            linear=self._ov,
            angular=self._ow,
            stamp=self.time,
            tick=self._tick,
        )

    def truth(self, episode: int, stamp: float) -> SimTruth:
        """The ground truth now, as the simulator publishes it (``stamp`` in the sender's clock)."""
        self._require_reset()
        return SimTruth(
            episode=episode,
            tick=self._tick,
            box_in_goal=self.box_in_goal(),
            robot_x=self._rx,
            robot_y=self._ry,
            robot_theta=self._rth,
            box_x=self._bx,
            box_y=self._by,
            box_theta=self._bth,
            stamp=stamp,
        )

    def _require_reset(self) -> None:
        if not self._ready:
            raise RuntimeError("call World.reset before reading the world")


def without_noise(config: WorldConfig | None = None) -> WorldConfig:
    """``config`` (default: the default one) with every bias and noise source switched off:
    an ideal drive, no slip, flat floor, a box that moves exactly as pushed and turns only
    from the lever of an off-centre push. For tests and for checking geometry by hand."""
    config = config or WorldConfig()
    return msgspec.structs.replace(
        config,
        actuator=ActuatorBias(1.0, 1.0, 1.0, 1.0, 0.0),
        slip=WheelSlip(0.0, 0.0, 0.0),
        floor_patches=(),
        box_friction=msgspec.structs.replace(
            config.box_friction, along_std=0.0, lateral_std=0.0, rotation_std=0.0
        ),
    )
