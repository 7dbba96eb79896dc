"""The task's two learners (``approach``, ``turn``): how they are built and kept (their
configuration, :class:`~controller.config.LearnerConfig` and
:class:`~controller.config.StateConfig`, is part of the controller's).

:func:`open_learners` gives the controller node both learners for one run:

- in memory (no ``StateConfig``): fresh learners, gone when the process ends;
- durable (a ``StateConfig``): one :class:`~controller.durable.DurableLearner` per
  sub-task in ``<state.dir>/<subtask>``, restored (snapshot + journal replay) on open and
  snapshotted on a clean close, plus the whole-task episode counter in
  ``<state.dir>/controller.json``, so a restarted controller numbers its episodes on from
  where it stopped instead of from 0.

The counter only labels episodes (their scenarios and noise seeds in the simulator); what was
learned lives in the journals. It is written atomically when an episode begins, so a crashed
episode's number is not used again.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from controller.config import ControllerConfig, LearnerConfig, StateConfig
from controller.durable import AgentSpec, DirectoryLock, DurableLearner, StateError
from controller.learning.state import write_atomic
from controller.task.agents import LEARNED_SUBTASKS, LearnedSubtask, agent_spec
from controller.task.behaviour import Agent
from controller.task.discretiser import Discretiser

COUNTER_NAME = "controller.json"
"""The episode counter's file name inside the state directory."""

def agent_specs(config: ControllerConfig) -> dict[LearnedSubtask, AgentSpec]:
    """The learner of each learned sub-task of ``config`` (:func:`controller.task.agents.
    agent_spec`, the one way every runner builds them), over its discretiser's states."""
    discretiser = Discretiser(config.discretiser)
    specs = {}
    for subtask in LEARNED_SUBTASKS:
        learner: LearnerConfig = getattr(config, subtask)
        specs[subtask] = agent_spec(subtask, learner.name, seed=learner.seed,
                                    discretiser=discretiser, **learner.params)
    return specs


@dataclass(slots=True)
class TaskLearners:
    """The two learners of one controller run and the number of the next task episode."""

    approach: Agent
    turn: Agent
    next_episode: int
    counter: Path | None
    """Where :meth:`episode_started` keeps ``next_episode`` (None: in memory only)."""

    def episode_started(self, number: int) -> None:
        """Task episode ``number`` began: the next one is ``number + 1`` (kept durably, so a
        restart after a crash mid-episode does not reuse the number)."""
        self.next_episode = number + 1
        if self.counter is not None:
            write_atomic(self.counter, json.dumps({"next_episode": self.next_episode}).encode())

    def describe(self) -> str:
        """One line about where learning stands (for the log and the service status)."""
        if self.counter is None:
            return "learning in memory"
        parts = []
        for name, learner in (("approach", self.approach), ("turn", self.turn)):
            assert isinstance(learner, DurableLearner)
            progress = learner.progress
            parts.append(f"{name} {progress.steps} steps / {progress.episodes} episodes")
        return (f"state {self.counter.parent}: {', '.join(parts)}; next task episode "
                f"{self.next_episode}")


@contextlib.contextmanager
def open_learners(
    specs: Mapping[LearnedSubtask, AgentSpec], state: StateConfig | None
) -> Iterator[TaskLearners]:
    """Both learners for a run, in memory or restored from ``state.dir``.

    The state directory's writer lock is held for the whole block (and each learner's in its
    own directory). Leaving the block normally snapshots each durable learner (a faster next
    start); leaving on an error only closes them (every recorded transition is already
    durable). Raises :class:`~controller.durable.StateError` when a directory holds another
    learner's experience or the episode counter is damaged, and its
    :class:`~controller.durable.StateLocked` when another process writes there.
    """
    if state is None:
        yield TaskLearners(specs["approach"].build(), specs["turn"].build(), 0, None)
        return
    directory = Path(state.dir)
    with contextlib.ExitStack() as stack:
        stack.enter_context(DirectoryLock(directory))  # one writer: StateLocked names the holder
        durable = {
            subtask: stack.enter_context(
                DurableLearner(directory / subtask, specs[subtask],
                               snapshot_every=state.snapshot_every,
                               keep_snapshots=state.keep_snapshots)
            )
            for subtask in LEARNED_SUBTASKS
        }
        counter = directory / COUNTER_NAME
        yield TaskLearners(durable["approach"], durable["turn"], read_counter(counter), counter)


def read_counter(path: Path) -> int:
    """The next task episode kept in ``path`` (0 when there is none yet); StateError when
    the file is damaged."""
    if not path.exists():
        return 0
    try:
        value = json.loads(path.read_text())["next_episode"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise StateError(f"{path}: not an episode counter ({error}); delete it to number "
                         "episodes from 0 again") from None
    if not isinstance(value, int) or value < 0:
        raise StateError(f"{path}: next_episode must be an integer >= 0, got {value!r}")
    return value
