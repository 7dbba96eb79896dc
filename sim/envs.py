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

import dataclasses
import math
from abc import ABC, abstractmethod
from typing import Any

import gymnasium as gym
import msgspec
import numpy as np

from controller.task import (
    N_TURN_STATES,
    Discretiser,
    Perception,
    Primitive,
    PrimitiveExecutor,
    SearchRule,
    SonarGuard,
    TaskFrame,
)
from controller.task.config import TaskSections
from interfaces.messages import Odometry, SonarScan
from sim.scene import Scene, SceneConfig, reset_world, scene
from sim.sensors import Camera, CameraConfig, SonarConfig, SonarRing, default_sonar_geometry
from sim.world import SCENARIOS, Pose, World, WorldConfig


class TaskSimConfig(TaskSections, frozen=True, forbid_unknown_fields=True):
    """Everything the in-process task loop is made of, and the reset jitter (SI units): the
    task's sections as the controller has them (:class:`~controller.task.config.TaskSections`)
    and the simulated world and sensors around them."""

    world: WorldConfig = WorldConfig()
    camera: CameraConfig = CameraConfig()
    sonar: SonarConfig = SonarConfig()
    scene: SceneConfig = SceneConfig()
    """Scenarios and start-pose jitter of whole-task episodes (:mod:`sim.scene`); the
    approach envs start from their one configuration with the same jitter."""
    max_search_ticks: int = 600
    """A search that has not located box and goal after this many ticks is retried."""
    max_placements: int = 20
    """Placements tried by a reset before it gives up (each a fresh jittered scene)."""

    def __post_init__(self) -> None:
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

    def place(self, start: Scene) -> None:
        """Reset the world and the sensors' noise to ``start``; forget the objects."""
        reset_world(self.world, start)
        self.camera = Camera(self.config.camera, seed=start.camera_seed)
        self._seed_sonars(start.sonar_seed)
        self.perception.reset()
        self.executor.stop()
        self.ticks = 0

    def _seed_sonars(self, seed: int) -> None:
        """One sonar ring per guard cone (ahead, behind), each only the sonars the guard reads
        in that direction: a ray cast per beam ray is the costliest part of a tick."""
        seeds = np.random.SeedSequence(seed).generate_state(2)
        for forward, child in zip((True, False), seeds, strict=True):
            if forward in self._cones:
                self._cones[forward][1].reseed(int(child))
                continue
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

    def _sense(self) -> tuple[Odometry, SonarScan | None]:
        """This tick's camera frame fused, the guard's sonars read if a drive runs: the
        odometry to act on (the perception's, see :meth:`Perception.update`) and the scan."""
        sonar = self._guard_scan() if self.executor.needs_sonar else None
        odom = self.perception.update(
            self.world.odometry(), self.camera.observe(self.world), sonar, self.sonar_geometry
        )
        return odom, sonar

    def _tick(self, linear: float, angular: float) -> None:
        self.world.step(linear, angular)
        self.ticks += 1

    def search(self, return_to: float | None = None) -> bool:
        """Run the search rule until box and goal are located (and the robot faces the
        odometry heading ``return_to`` again, if given); False if it ran out of ticks."""
        self.search_rule.reset(return_to)
        for _ in range(self.config.max_search_ticks):
            odom, sonar = self._sense()
            command = self.search_rule.update(odom, self.perception, sonar)
            if self.search_rule.done:
                return True
            self._tick(command.linear, command.angular)
        return False

    def run(self, primitive: Primitive | int, *, target: float | None = None) -> bool:
        """Run one primitive to completion (see :meth:`PrimitiveExecutor.start`); True unless
        it timed out or was stopped by the sonar guard. It is measured in the odometry the
        perception corrects (:meth:`odometry`), as every tick of it is and as the whole task
        starts it: from the raw odometry, the motion a stall took back (the wheels slipping
        against a wall) shifted every later target, and a forward step could end at once."""
        executor = self.executor
        executor.start(primitive, self.odometry(), target=target)
        while True:
            odom, sonar = self._sense()
            command = executor.update(odom, sonar)
            if executor.done:
                return not executor.timed_out
            self._tick(command.linear, command.angular)

    def odometry(self) -> Odometry:
        """The pose the perception's estimates are in: the world's odometry, corrected."""
        return self.perception.corrected(self.world.odometry())

    def state(self, previous: int | None = None) -> int:
        """The robot's state (0..431) from the perception's estimates (``previous``: the last
        ``turn`` state, for region "A"'s hysteresis)."""
        return self.perception.state(self.odometry(), previous)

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


class _BoxPushEnv(gym.Env, ABC):  # Discrete spaces, plain int observations (as toy_text envs)
    """What both sub-task envs share: the sim, the Discrete(4) actions and the step loop."""

    metadata: dict[str, Any] = {"render_modes": []}
    holds_region_a = False
    """Whether a step's state keeps region "A" within its margin (``turn``, as the task does)."""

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
        previous = self._full_state
        completed = self.sim.run(int(action))
        self._between_steps()
        observation = self._observe(previous if self.holds_region_a else None)
        reward, terminated = self._outcome(previous, self._full_state)
        info = self._info(completed)
        info["success"] = terminated and self.discretiser.in_region_a(self._full_state)
        return observation, reward, terminated, False, info

    def _observe(self, previous: int | None = None) -> int:
        self._full_state = self.sim.state(previous)
        return self._local(self._full_state)

    def _info(self, completed: bool) -> dict[str, Any]:
        """What a step did: full and true state ids, ticks so far, whether the primitive ran
        to its end; ``step`` adds ``success``: the step ended the sub-task at its goal (both
        sub-tasks end well only in region "A"; ``turn`` fails by leaving it)."""
        return {
            "state": self._full_state,
            "true_state": self.sim.true_state(),
            "ticks": self.sim.ticks,
            "completed": completed,
        }

    def _between_steps(self) -> None:
        """What the task does between two learning steps (nothing, unless a sub-task says)."""

    @abstractmethod
    def _place(self, seed: int) -> bool:
        """Set up one start scene from ``seed``; False when it is unusable (retry)."""

    @abstractmethod
    def _local(self, state: int) -> int:
        """The sub-task's observation of a full 432-state id."""

    @abstractmethod
    def _outcome(self, previous: int, state: int) -> tuple[float, bool]:
        """Reward and termination of a step from ``previous`` to ``state`` (full ids)."""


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
        self.scene = msgspec.structs.replace(self.sim.config.scene, scenarios=(initial_config,))
        self.observation_space = gym.spaces.Discrete(self.discretiser.n_states)

    def _place(self, seed: int) -> bool:
        self.sim.place(scene(self.scene, seed, 0))
        return self.sim.search() and not self.discretiser.in_region_a(self.sim.state())

    def _between_steps(self) -> None:
        """Search again when an estimate went stale, as the whole task's approach does
        (``search.relocalise``, :meth:`controller.task.BoxPushTask`)."""
        odom = self.sim.odometry()
        if self.sim.search_rule.look_needed(odom, self.sim.perception):
            self.sim.search(return_to=odom.theta)

    def _local(self, state: int) -> int:
        return state

    def _outcome(self, previous: int, state: int) -> tuple[float, bool]:
        return self.discretiser.approach_outcome(state, previous)


class BoxPushTurnEnv(_BoxPushEnv):
    """``turn``: in region "A", turn until facing the goal direction (24 states).

    ``reset`` puts the robot at a random pose inside "A" (true geometry) with box and goal
    already located, then turns it to a random task-frame heading. Reward 1 with heading
    sector 0 in "A" (terminated); leaving "A" terminates with the discretiser's
    ``turn_failure_reward`` (-1; the paper's task: 0) (the observation is then
    the "A" cell on the same side, see :meth:`Discretiser.turn_index`).
    """

    seed_sigma = 0.05
    """Standard deviation (m) of the start estimates of box and goal around the truth."""
    holds_region_a = True

    def __init__(self, config: TaskSimConfig | None = None) -> None:
        super().__init__(config)
        self.observation_space = gym.spaces.Discrete(N_TURN_STATES)

    def _place(self, seed: int) -> bool:
        sim, rng = self.sim, np.random.default_rng(seed)
        start = scene(msgspec.structs.replace(sim.config.scene, scenarios=("a",)), seed, 0)
        box = start.box
        frame = TaskFrame.from_points((box.x, box.y), start.goal)
        clearance = sim.config.world.robot_radius + sim.config.world.box_side / math.sqrt(2.0)
        outer = self.discretiser.config.ring_bounds[0]
        distance = rng.uniform(clearance + 0.02, outer - 0.05)
        bearing = math.radians(rng.uniform(155.0, 205.0))
        x, y = frame.inverse_point(distance * math.cos(bearing), distance * math.sin(bearing))
        sim.place(dataclasses.replace(start, robot=Pose(x, y, rng.uniform(-math.pi, math.pi))))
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

    def _outcome(self, previous: int, state: int) -> tuple[float, bool]:
        return self.discretiser.turn_outcome(state, previous)
