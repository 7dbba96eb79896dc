"""Gymnasium envs of the two learned sub-tasks, run on the simulated world in-process.

``sspql/BoxPushApproach-v0`` (``initial_config="a"`` or ``"b"``, the paper's Fig. 7) and
``sspql/BoxPushTurn-v0``. One env step is one motion primitive run to completion by the
controller's own :class:`~controller.task.PrimitiveExecutor` on the world's odometry, while the
camera feeds the controller's :class:`~controller.task.Perception`; the observation is the
state computed from the perception's estimates (never the simulator's truth), and reward and
termination are the discretiser's (SPEC section 2); the registrations truncate episodes after
500 (approach) and 100 (turn) steps. ``reset`` places the scene, then runs the
``search`` rule (turn until box and goal are located) before the first observation; those
ticks are not env steps. All randomness comes from ``reset(seed=...)``.

:class:`TaskSim` is the in-process loop (world, sensors, perception, primitives) the envs, the
paper bench and its optimal-policy model share.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import gymnasium as gym
import msgspec
import numpy as np

from controller.task import (
    N_TURN_STATES,
    Discretiser,
    DiscretiserConfig,
    GuardConfig,
    Perception,
    PerceptionConfig,
    Primitive,
    PrimitiveConfig,
    PrimitiveExecutor,
    SearchConfig,
    SearchRule,
    SonarGuard,
    TaskFrame,
)
from interfaces.messages import SonarScan
from sim.sensors import Camera, CameraConfig, SonarConfig, SonarRing, default_sonar_geometry
from sim.world import SCENARIOS, Pose, World, WorldConfig


class TaskSimConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything the in-process task loop is made of, and the reset jitter (SI units)."""

    world: WorldConfig = WorldConfig()
    camera: CameraConfig = CameraConfig()
    sonar: SonarConfig = SonarConfig()
    discretiser: DiscretiserConfig = DiscretiserConfig()
    perception: PerceptionConfig = PerceptionConfig()
    primitives: PrimitiveConfig = PrimitiveConfig()
    guard: GuardConfig = GuardConfig()
    search: SearchConfig = SearchConfig()
    jitter_position: float = 0.05
    """Standard deviation (m) of the robot's and box's start position around the scenario."""
    jitter_heading: float = math.radians(5.0)
    """Standard deviation (rad) of the robot's and box's start heading."""
    max_search_ticks: int = 600
    """A search that has not located box and goal after this many ticks is retried."""
    max_placements: int = 20
    """Placements tried by a reset before it gives up (each a fresh jittered scene)."""

    def __post_init__(self) -> None:
        for name in ("jitter_position", "jitter_heading"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TaskSimConfig.{name} must be finite and >= 0, got {value}")
        for name in ("max_search_ticks", "max_placements"):
            if getattr(self, name) < 1:
                raise ValueError(f"TaskSimConfig.{name} must be >= 1")


class TaskSim:
    """World, camera, the guard's sonars, perception and primitive executor, in-process."""

    def __init__(self, config: TaskSimConfig | None = None) -> None:
        self.config = cfg = config or TaskSimConfig()
        self.discretiser = Discretiser(cfg.discretiser)
        self.perception = Perception(cfg.perception, self.discretiser)
        self.sonar_geometry = default_sonar_geometry()
        self.guard = SonarGuard(self.sonar_geometry, cfg.guard)
        self.executor = PrimitiveExecutor(cfg.primitives, guard=self.guard)
        self.search_rule = SearchRule(self.executor, cfg.search)
        self.world = World(cfg.world, seed=0)
        self.camera = Camera(cfg.camera, seed=0)
        self._cones: dict[bool, tuple[list[int], SonarRing]] = {}
        self._seed_sonars(0)
        self.ticks = 0
        """Control ticks stepped since the last :meth:`place`."""

    def place(self, robot: Pose, box: Pose, goal: tuple[float, float], seed: int) -> None:
        """Reset the world to this scene with fresh noise from ``seed``; forget the objects."""
        seeds = np.random.SeedSequence(seed).generate_state(3)
        self.world.reset(robot=robot, box=box, goal=goal, seed=int(seeds[0]))
        self.camera = Camera(self.config.camera, seed=int(seeds[1]))
        self._seed_sonars(int(seeds[2]))
        self.perception.reset()
        self.executor.stop()
        self.ticks = 0

    def _seed_sonars(self, seed: int) -> None:
        """One sonar ring per guard cone (ahead, behind), each only the sonars the guard reads
        in that direction: a ray cast per beam ray is the costliest part of a tick."""
        seeds = np.random.SeedSequence(seed).generate_state(2)
        for forward, child in zip((True, False), seeds, strict=True):
            indices = self.guard.ahead if forward else self.guard.behind
            angles = [self.sonar_geometry.angles[i] for i in indices]
            geometry = msgspec.structs.replace(self.sonar_geometry, angles=angles)
            self._cones[forward] = (
                indices,
                SonarRing(geometry, config=self.config.sonar, seed=int(child)),
            )

    def _guard_scan(self) -> SonarScan:
        """A full-ring scan in which only the cone of the running drive was read (the other
        sonars marked invalid): what the guard needs, at a fraction of the ray casts."""
        indices, ring = self._cones[self.executor.primitive is Primitive.FORWARD]
        part = ring.scan(self.world)
        n = len(self.sonar_geometry.angles)
        ranges, valid = [part.max_range] * n, [False] * n
        for index, reading, ok in zip(indices, part.ranges, part.valid, strict=True):
            ranges[index], valid[index] = reading, ok
        return msgspec.structs.replace(part, ranges=ranges, ages=[0.0] * n, valid=valid)

    def _tick(self, linear: float, angular: float) -> None:
        self.world.step(linear, angular)
        self.ticks += 1

    def search(self) -> bool:
        """Run the search rule until box and goal are located; False if it ran out of ticks."""
        self.search_rule.reset()
        for _ in range(self.config.max_search_ticks):
            odom = self.world.odometry()
            self.perception.update(odom, self.camera.observe(self.world))
            sonar = self._guard_scan() if self.executor.needs_sonar else None
            command = self.search_rule.update(odom, self.perception, sonar)
            if self.search_rule.done:
                return True
            self._tick(command.linear, command.angular)
        return False

    def run(self, primitive: Primitive | int, *, target: float | None = None) -> bool:
        """Run one primitive to completion (see :meth:`PrimitiveExecutor.start`); True unless
        it timed out or was stopped by the sonar guard."""
        executor = self.executor
        executor.start(primitive, self.world.odometry(), target=target)
        while True:
            odom = self.world.odometry()
            self.perception.update(odom, self.camera.observe(self.world))
            sonar = self._guard_scan() if executor.needs_sonar else None
            command = executor.update(odom, sonar)
            if executor.done:
                return not executor.timed_out
            self._tick(command.linear, command.angular)

    def state(self) -> int:
        """The robot's state (0..431) from the perception's estimates."""
        return self.perception.state(self.world.odometry())

    def true_state(self) -> int:
        """The state the simulator's truth would give (for diagnostics, never for learning)."""
        world = self.world
        frame = TaskFrame.from_points((world.box.x, world.box.y), world.goal)
        robot = world.robot
        return self.discretiser.state_in(frame, robot.x, robot.y, robot.theta)

    def perceive_truth(self, rng: np.random.Generator, sigma: float) -> None:
        """Seed the estimates from the truth plus Gaussian noise of std ``sigma`` (m), as a
        robot that has already located both objects would hold them. Call right after
        :meth:`place`, while odometry still equals the true pose."""
        world, stamp = self.world, self.world.time
        bx, by = np.array([world.box.x, world.box.y]) + rng.normal(0.0, sigma, 2)
        gx, gy = np.array(world.goal) + rng.normal(0.0, sigma, 2)
        self.perception.seed("box", float(bx), float(by), sigma, stamp)
        self.perception.seed("goal", float(gx), float(gy), sigma, stamp)


def jittered(pose: Pose, rng: np.random.Generator, position: float, heading: float) -> Pose:
    """``pose`` moved by Gaussian noise of std ``position`` (m) and ``heading`` (rad)."""
    dx, dy, dth = rng.normal(0.0, 1.0, 3)
    return Pose(pose.x + position * dx, pose.y + position * dy, pose.theta + heading * dth)


class _BoxPushEnv(gym.Env, ABC):  # Discrete spaces, plain int observations (as toy_text envs)
    """What both sub-task envs share: the sim, the Discrete(4) actions and the step loop."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, config: TaskSimConfig | None = None) -> None:
        if config is not None and not isinstance(config, TaskSimConfig):
            raise TypeError(f"config must be a TaskSimConfig, got {type(config).__name__}")
        self.sim = TaskSim(config)
        self.discretiser = self.sim.discretiser
        self.action_space = gym.spaces.Discrete(len(Primitive))
        self._full_state = -1

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        for _ in range(self.sim.config.max_placements):
            if self._place(int(self.np_random.integers(2**63))):
                return self._observe(), self._info(completed=True)
        raise RuntimeError(
            f"{type(self).__name__}: no usable start after "
            f"{self.sim.config.max_placements} placements (search never located box and goal)"
        )

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in 0..3, got {action!r}")
        completed = self.sim.run(int(action))
        observation = self._observe()
        reward, terminated = self._outcome(self._full_state)
        return observation, reward, terminated, False, self._info(completed)

    def _observe(self) -> int:
        self._full_state = self.sim.state()
        return self._local(self._full_state)

    def _info(self, completed: bool) -> dict[str, Any]:
        return {
            "state": self._full_state,
            "true_state": self.sim.true_state(),
            "ticks": self.sim.ticks,
            "completed": completed,
        }

    @abstractmethod
    def _place(self, seed: int) -> bool:
        """Set up one start scene from ``seed``; False when it is unusable (retry)."""

    @abstractmethod
    def _local(self, state: int) -> int:
        """The sub-task's observation of a full 432-state id."""

    @abstractmethod
    def _outcome(self, state: int) -> tuple[float, bool]:
        """Reward and termination of arriving in ``state``."""


class BoxPushApproachEnv(_BoxPushEnv):
    """``approach``: from scenario "a" or "b" to region "A" behind the box (432 states).

    Reward 1 on the step that enters "A" (terminated), 0 otherwise. A start whose estimated
    state is already in "A" is re-placed.
    """

    def __init__(self, initial_config: str = "a", config: TaskSimConfig | None = None) -> None:
        if initial_config not in SCENARIOS:
            raise ValueError(
                f"initial_config must be one of {sorted(SCENARIOS)}, got {initial_config!r}"
            )
        super().__init__(config)
        self.scenario = SCENARIOS[initial_config]
        self.observation_space = gym.spaces.Discrete(self.discretiser.n_states)

    def _place(self, seed: int) -> bool:
        cfg, rng = self.sim.config, np.random.default_rng(seed)
        robot = jittered(self.scenario.robot, rng, cfg.jitter_position, cfg.jitter_heading)
        box = jittered(self.scenario.box, rng, cfg.jitter_position, cfg.jitter_heading)
        self.sim.place(robot, box, self.scenario.goal, seed)
        return self.sim.search() and not self.discretiser.in_region_a(self.sim.state())

    def _local(self, state: int) -> int:
        return state

    def _outcome(self, state: int) -> tuple[float, bool]:
        return self.discretiser.approach_outcome(state)


class BoxPushTurnEnv(_BoxPushEnv):
    """``turn``: in region "A", turn until facing the goal direction (24 states).

    ``reset`` puts the robot at a random pose inside "A" (true geometry) with box and goal
    already located, then turns it to a random task-frame heading. Reward 1 with heading
    sector 0 in "A" (terminated); leaving "A" terminates with reward 0 (the observation is then
    the "A" cell on the same side, see :meth:`Discretiser.turn_index`).
    """

    seed_sigma = 0.05
    """Standard deviation (m) of the start estimates of box and goal around the truth."""

    def __init__(self, config: TaskSimConfig | None = None) -> None:
        super().__init__(config)
        self.observation_space = gym.spaces.Discrete(N_TURN_STATES)

    def _place(self, seed: int) -> bool:
        sim, rng = self.sim, np.random.default_rng(seed)
        scenario = SCENARIOS["a"]
        box = jittered(scenario.box, rng, sim.config.jitter_position, sim.config.jitter_heading)
        frame = TaskFrame.from_points((box.x, box.y), scenario.goal)
        clearance = sim.config.world.robot_radius + sim.config.world.box_side / math.sqrt(2.0)
        outer = self.discretiser.config.ring_bounds[0]
        distance = rng.uniform(clearance + 0.02, outer - 0.05)
        bearing = math.radians(rng.uniform(155.0, 205.0))
        x, y = frame.inverse_point(distance * math.cos(bearing), distance * math.sin(bearing))
        robot = Pose(x, y, rng.uniform(-math.pi, math.pi))
        sim.place(robot, box, scenario.goal, seed)
        # From inside "A" the box hides the goal marker, so the search rule cannot work here:
        # start as ``approach`` ends, with both objects located (estimates seeded near the
        # truth with the uncertainty a search leaves).
        sim.perceive_truth(rng, self.seed_sigma)
        heading = rng.uniform(-math.pi, math.pi)
        odom = sim.world.odometry()
        turn = math.remainder(
            sim.perception.task_frame().inverse_heading(heading) - odom.theta, 2.0 * math.pi
        )
        sim.run(Primitive.TURN_LEFT if turn >= 0.0 else Primitive.TURN_RIGHT, target=turn)
        reward, terminated = self.discretiser.turn_outcome(sim.state())
        return not terminated

    def _local(self, state: int) -> int:
        return self.discretiser.turn_index(state)

    def _outcome(self, state: int) -> tuple[float, bool]:
        return self.discretiser.turn_outcome(state)
