"""One scene per (scenario, seed, episode): where everything starts, and the noise seeds.

Every runner of whole-task episodes takes its episodes from here: the simulated base of
``sspql sim``, ``sspql inprocess``, the hardware-in-the-loop world and the Gymnasium envs. So
the same seed gives the same episode everywhere (a service run can be replayed in one
process), and episode ``n``'s scene never depends on the episodes before it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import msgspec
import numpy as np

from runtime.seeding import episode_seed
from runtime.validation import check_range
from sim.world import SCENARIOS, Pose, World

STREAMS = ("world", "sonar", "camera", "placement")
"""The independent random streams of an episode."""


class SceneConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which scenarios episodes start from and how much their start poses vary (SI units).

    Episode ``n`` starts from ``SCENARIOS[scenarios[n % len(scenarios)]]``, robot and box
    each moved by Gaussian noise of std ``jitter_position`` (m) and turned by
    ``jitter_heading`` (rad).
    """

    scenarios: tuple[str, ...] = ("a", "b")
    jitter_position: float = 0.05
    jitter_heading: float = math.radians(5.0)

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ValueError("SceneConfig.scenarios must name at least one scenario")
        for name in self.scenarios:
            if name not in SCENARIOS:
                raise ValueError(
                    f"SceneConfig.scenarios: unknown scenario {name!r} (known: "
                    f"{', '.join(sorted(SCENARIOS))})"
                )
        check_range("SceneConfig.jitter_position", self.jitter_position, 0.0, 1.0)
        check_range("SceneConfig.jitter_heading", self.jitter_heading, 0.0, math.pi)


def stream_seed(seed: int, episode: int, stream: str) -> int:
    """A seed for ``stream`` (one of :data:`STREAMS`) of ``episode`` of a run seeded ``seed``,
    independent of every other stream and episode (the learners' episode seeds, with the
    stream as one more index)."""
    return episode_seed(seed, episode, STREAMS.index(stream))


def jittered(pose: Pose, rng: np.random.Generator, position: float, heading: float) -> Pose:
    """``pose`` moved by Gaussian noise of std ``position`` (m) and ``heading`` (rad)."""
    dx, dy, dth = rng.normal(0.0, 1.0, 3).tolist()
    return Pose(pose.x + position * dx, pose.y + position * dy, pose.theta + heading * dth)


@dataclass(frozen=True, slots=True)
class Scene:
    """Everything an episode starts with: the scenario's name, true poses, goal centre (m),
    and the seeds of the world's and the sensors' noise."""

    scenario: str
    robot: Pose
    box: Pose
    goal: tuple[float, float]
    world_seed: int
    sonar_seed: int
    camera_seed: int


def scene(config: SceneConfig, seed: int, episode: int) -> Scene:
    """The scene of episode ``episode`` of a run seeded ``seed``."""
    if seed < 0 or episode < 0:
        raise ValueError(f"seed and episode must be >= 0, got {seed} and {episode}")
    name = config.scenarios[episode % len(config.scenarios)]
    start = SCENARIOS[name]
    rng = np.random.default_rng(stream_seed(seed, episode, "placement"))
    position, heading = config.jitter_position, config.jitter_heading
    return Scene(
        scenario=name,
        robot=jittered(start.robot, rng, position, heading),
        box=jittered(start.box, rng, position, heading),
        goal=start.goal,
        world_seed=stream_seed(seed, episode, "world"),
        sonar_seed=stream_seed(seed, episode, "sonar"),
        camera_seed=stream_seed(seed, episode, "camera"),
    )


def reset_world(world: World, start: Scene) -> None:
    """Put ``world`` where ``start`` begins: robot, box and goal placed, its noise re-seeded."""
    world.reset(robot=start.robot, box=start.box, goal=start.goal, seed=start.world_seed)


Sample = TypeVar("Sample", bound=msgspec.Struct)
"""A sample message with ``tick`` and ``stamp`` fields (odometry, scans, frames, truth)."""


class RunClock:
    """The run's clock, on which every runner stamps its samples: ticks count over the whole
    run (never reset, so an answer to a tick of an earlier episode can never match), each
    episode's first tick is one after the last tick of the episode before, and a tick's time is
    ``tick * dt`` (s). The controller's filters take differences of these stamps, so a run
    replayed in one process (``sspql inprocess``) must stamp exactly as the simulated base does
    to give the same episodes to the last bit."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.tick = 0

    @property
    def time(self) -> float:
        """Time of the current tick (s)."""
        return self.tick * self.dt

    def advance(self) -> None:
        """The next tick: the world stepped, or a new episode's first tick."""
        self.tick += 1

    def stamp(self, sample: Sample) -> Sample:
        """``sample`` stamped with the current tick and its time."""
        return msgspec.structs.replace(sample, tick=self.tick, stamp=self.time)
