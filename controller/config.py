"""The controller's configuration: one type, the deployment file's ``[controller]`` table
(:class:`ControllerConfig`) with its learners (:class:`LearnerConfig`), and the wiring the
rest of a deployment gives it (:class:`Wiring`) with where the learners are kept
(:class:`StateConfig`).

Every node reads the whole deployment file, so this module imports no learner's work (the
learner registry only checks names and parameters; :mod:`controller.learners` builds and
keeps them)."""

from __future__ import annotations

from typing import Any, Literal, Union

import msgspec

from controller.fleet.config import FleetConfig
from controller.learning import learner_config
from controller.task.agents import task_params
from controller.task.behaviour import TaskConfig
from controller.task.config import TaskSections
from controller.task.rules import PushConfig
from interfaces.keys import Keys, check_name
from interfaces.messages import BlobList, Message, Odometry, SimFrame, SimTruth, SonarScan
from runtime.validation import check_positive

LearnerParam = Union[bool, int, float, str, list[int]]  # noqa: UP007 - msgspec needs a union


class LearnerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One learner: its registry name in :func:`controller.learning.make_agent`, its seed and
    the keyword parameters (``alpha``, ``gamma``, ``epsilon``, ``w_ssp``, ...) that override
    the task's tuned ones (:func:`controller.task.task_params`, the same the paper bench
    runs); the result is validated by the learner registry when the config is made."""

    name: str = "sspql"
    seed: int = 0
    params: dict[str, LearnerParam] = {}

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"LearnerConfig.seed must be >= 0, got {self.seed}")
        learner_config(self.name, **self.effective_params())  # ValueError naming a bad input

    def effective_params(self) -> dict[str, Any]:
        """The parameters this learner runs with: the task's, then :attr:`params`."""
        return task_params(self.name, **self.params)


class StateConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where the learned state lives (one sub-directory per learned sub-task) and how often
    it is snapshotted (every ``snapshot_every`` sub-task episodes; the ``keep_snapshots``
    newest kept)."""

    dir: str = "/var/lib/sspql"
    snapshot_every: int = 10
    keep_snapshots: int = 2

    def __post_init__(self) -> None:
        if not self.dir:
            raise ValueError("StateConfig.dir must not be empty")
        if self.snapshot_every < 1:
            raise ValueError(f"StateConfig.snapshot_every must be >= 1, got {self.snapshot_every}")
        if self.keep_snapshots < 2:
            raise ValueError(
                f"StateConfig.keep_snapshots must be >= 2 (a previous snapshot to fall back "
                f"on), got {self.keep_snapshots}"
            )


class ControllerConfig(TaskSections, frozen=True, forbid_unknown_fields=True):
    """The controller, as the deployment file's ``[controller]`` table holds it. Times in
    seconds.

    ``name``: its node name. ``episodes``: stop after this many finished (not interrupted)
    episodes of this run; 0 runs until stopped. ``max_episode_ticks``: end an episode after
    this many control ticks (0: never). ``approach`` / ``turn``: the learners of the two
    learned sub-tasks. ``geometry_timeout_s``: how long to keep asking for the sonar geometry
    at start-up before running without the sonar ``guard``. ``task`` (step limits) and
    ``push`` (the push rule) configure the parts of the task only the controller runs; the
    sections it shares with the simulator come from
    :class:`~controller.task.config.TaskSections`. How it is wired into a deployment (robot,
    simulator, drivers, state) is :class:`Wiring`.
    """

    name: str = "controller"
    episodes: int = 0
    max_episode_ticks: int = 0
    stale_s: float = 0.5
    reset_timeout_s: float = 1.0
    geometry_timeout_s: float = 5.0
    episodes_file: str = ""
    approach: LearnerConfig = LearnerConfig(seed=0)
    turn: LearnerConfig = LearnerConfig(seed=1)
    task: TaskConfig = TaskConfig()
    push: PushConfig = PushConfig()

    def __post_init__(self) -> None:
        check_name("ControllerConfig.name", self.name)
        for name in ("stale_s", "reset_timeout_s", "geometry_timeout_s"):
            check_positive(f"ControllerConfig.{name}", getattr(self, name))
        for name in ("episodes", "max_episode_ticks"):
            if getattr(self, name) < 0:
                raise ValueError(f"ControllerConfig.{name} must be >= 0")


class Wiring(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How a controller is wired into its deployment (what the deployment file says around
    the ``[controller]`` table, or the command line): the robot's name in the keys, the time
    mode, whether a simulator runs (it resets the episodes and tells the truth), the
    ``drivers`` whose liveliness tokens must be present (and whose faults pause it) to
    command, where the learners are kept (``state``; None: in memory) and the fleet it shares
    its transitions with (``fleet``; None: it learns alone)."""

    robot: str = "sim"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    sim: bool = True
    drivers: tuple[str, ...] = ("sim-base",)
    state: StateConfig | None = None
    fleet: FleetConfig | None = None
    """The fleet this controller shares its transitions with (:mod:`controller.fleet`)."""

    def __post_init__(self) -> None:
        if self.mode == "lockstep" and not self.sim:
            raise ValueError("Wiring: lockstep needs a simulator (sim = true)")
        if self.fleet is not None:
            self.fleet.check_member(self.robot)


def sensor_subscriptions(
    wiring: Wiring, keys: Keys
) -> tuple[tuple[str, type[Message]], ...]:
    """What the controller wired by ``wiring`` subscribes to for its sensors: in lockstep the
    simulator's frames only, in real time each interface (and the truth against a simulator)."""
    if wiring.mode == "lockstep":
        return ((keys.sim_frame, SimFrame),)
    truth = ((keys.sim_truth, SimTruth),) if wiring.sim else ()
    return (
        (keys.odom, Odometry),
        (keys.sonar_ranges, SonarScan),
        (keys.camera_blobs, BlobList),
        *truth,
    )
