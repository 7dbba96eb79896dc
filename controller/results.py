"""What a controller run reports: one record per whole-task episode and the run's result.

Apart from the node (:mod:`controller.node`) so that what reads them (``sspql sim``, the run
log, the benchmarks) imports these types, not the process.
"""

from __future__ import annotations

from collections import Counter

import msgspec

from controller.task.agents import LEARNED_SUBTASKS
from controller.task.behaviour import Subtask

SUBTASKS = (Subtask.SEARCH, Subtask.APPROACH, Subtask.TURN, Subtask.PUSH)
"""The sub-tasks an episode's counts are reported for, in order."""



class EpisodeRecord(msgspec.Struct, frozen=True):
    """One whole-task episode as the controller saw it.

    ``outcome``: one of :data:`controller.outcomes.OUTCOMES` ("in goal", "believed in goal",
    "tick limit" at ``max_episode_ticks``, "interrupted" when paused: not a learning result).
    ``steps``: learning steps of approach and turn; ``ticks``: control ticks per sub-task.
    """

    episode: int
    scenario: str
    outcome: str
    success: bool
    steps: dict[str, int]
    ticks: dict[str, int]
    wall_s: float
    pushes: list[str] = msgspec.field(default_factory=list)
    """How each push ended (:data:`controller.outcomes.PUSH_OUTCOMES`)."""


class EpisodeCounts:
    """Counts of the episode running now."""

    def __init__(self, number: int, scenario: str, now: float) -> None:
        self.number = number
        self.scenario = scenario
        self.started = now
        self.steps: Counter[str] = Counter()
        self.ticks: Counter[str] = Counter()
        self.pushes: list[str] = []

    def record(self, outcome: str, success: bool, now: float) -> EpisodeRecord:
        return EpisodeRecord(
            episode=self.number,
            scenario=self.scenario,
            outcome=outcome,
            success=success,
            steps={str(s): self.steps[str(s)] for s in SUBTASKS if s in LEARNED_SUBTASKS},
            ticks={str(s): self.ticks[str(s)] for s in SUBTASKS},
            wall_s=now - self.started,
            pushes=list(self.pushes),
        )



class ControllerResult(msgspec.Struct):
    """What a controller run did; ``tick_compute_s``: per answered tick (the latest 100,000),
    from its last sample leaving the inbox to its command being sent."""

    episodes: list[EpisodeRecord]
    dropped: dict[str, int]
    ticks: int
    wall_s: float
    tick_compute_s: list[float]
    cpu_s: float = 0.0
    """Processor time (s, all threads) of the run once ready (start-up left out)."""
    recorder_cpu_s: float = 0.0
    """Processor time (s) of its Rerun recorder process once started (0 without one)."""

