"""The controller's configuration: run limits, wiring, the task's parts and both learners."""

from __future__ import annotations

from typing import Literal

import msgspec

from controller.learners import LearnerConfig, StateConfig
from controller.task import (
    DiscretiserConfig,
    GuardConfig,
    PerceptionConfig,
    PrimitiveConfig,
    PushConfig,
    SearchConfig,
    TaskConfig,
)
from interfaces.keys import Keys
from interfaces.messages import BlobList, Message, Odometry, SimFrame, SimTruth, SonarScan
from interfaces.validation import check_positive


class ControllerNodeConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The controller node. Times in seconds.

    ``episodes``: stop after this many finished (not interrupted) episodes of this run; 0
    runs until stopped. ``max_episode_ticks``: end an episode after this many control ticks
    (0: never). ``drivers``: the nodes whose liveliness tokens must be present (and whose
    faults pause it) to command. ``approach`` / ``turn``: the learners of the two learned
    sub-tasks; ``state``: where they are kept (None: in memory). ``geometry_timeout_s``: how
    long to keep asking for the sonar geometry at start-up before running without the sonar
    ``guard``. The rest configures the task's parts (step limits, states, perception,
    primitives, the search and push rules).
    """

    robot: str = "sim"
    name: str = "controller"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    sim: bool = True
    drivers: tuple[str, ...] = ("sim-base",)
    episodes: int = 0
    max_episode_ticks: int = 0
    stale_s: float = 0.5
    reset_timeout_s: float = 1.0
    geometry_timeout_s: float = 5.0
    episodes_file: str = ""
    approach: LearnerConfig = LearnerConfig(seed=0)
    turn: LearnerConfig = LearnerConfig(seed=1)
    state: StateConfig | None = None
    task: TaskConfig = TaskConfig()
    discretiser: DiscretiserConfig = DiscretiserConfig()
    perception: PerceptionConfig = PerceptionConfig()
    primitives: PrimitiveConfig = PrimitiveConfig()
    guard: GuardConfig = GuardConfig()
    search: SearchConfig = SearchConfig()
    push: PushConfig = PushConfig()

    def __post_init__(self) -> None:
        for name in ("stale_s", "reset_timeout_s", "geometry_timeout_s"):
            check_positive(f"ControllerNodeConfig.{name}", getattr(self, name))
        for name in ("episodes", "max_episode_ticks"):
            if getattr(self, name) < 0:
                raise ValueError(f"ControllerNodeConfig.{name} must be >= 0")
        if self.mode == "lockstep" and not self.sim:
            raise ValueError("ControllerNodeConfig: lockstep needs a simulator (sim = true)")


def sensor_subscriptions(
    config: ControllerNodeConfig, keys: Keys
) -> tuple[tuple[str, type[Message]], ...]:
    """What the controller of ``config`` subscribes to for its sensors: in lockstep the
    simulator's frames only, in real time each interface (and the truth against a simulator)."""
    if config.mode == "lockstep":
        return ((keys.sim_frame, SimFrame),)
    truth = ((keys.sim_truth, SimTruth),) if config.sim else ()
    return (
        (keys.odom, Odometry),
        (keys.sonar_ranges, SonarScan),
        (keys.camera_blobs, BlobList),
        *truth,
    )
