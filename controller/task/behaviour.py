"""The box-pushing task as a tick-based state machine: search -> approach -> turn -> push.

``search`` and ``push`` are rules (:mod:`controller.task.rules`); ``approach`` and ``turn``
are learned. A learning step is one motion primitive run to completion: when it ends, the state
is read from the perception's estimates, the sub-task's reward and termination come from the
discretiser, the agent observes the transition and picks the next primitive. Sub-task
episodes end on termination or the step limit; a failed ``turn`` (the robot left region "A")
goes back to ``approach``, a failed ``push`` (the box was lost) to ``search``. The whole task
is done when the estimated box is in the estimated goal.

The same object runs in-process (``sspql inprocess``) and inside the Zenoh controller node:
it only sees odometry, camera blobs and sonar, and only answers velocity commands.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import msgspec

from controller.task.discretiser import Discretiser
from controller.task.perception import Perception
from controller.task.primitives import PrimitiveExecutor
from controller.task.rules import PushOutcome, PushRule, SearchRule
from interfaces.messages import BlobList, CmdVel, Odometry, SonarScan


class Agent(Protocol):
    """What the task needs of a learner (``controller.learning`` agents satisfy it)."""

    def act(self, s: int) -> int: ...

    def observe(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None: ...

    def end_episode(self) -> None: ...


class Subtask(StrEnum):
    """The phases of the task."""

    SEARCH = "search"
    APPROACH = "approach"
    TURN = "turn"
    PUSH = "push"
    DONE = "done"


@dataclass(frozen=True, slots=True)
class Transition:
    """One learning step of ``approach`` (432 states) or ``turn`` (24 states)."""

    subtask: Subtask
    s: int
    a: int
    r: float
    s_next: int
    terminated: bool


@dataclass(frozen=True, slots=True)
class EpisodeEnd:
    """The end of one sub-task episode.

    ``outcome``: "goal" (reached), "failed" (turn left "A", push lost the box), "staged" (a
    long push stopped part-way to sight the goal again), "truncated"
    (step or time limit) or "interrupted" (paused: not a real episode, leave it out of counts).
    ``steps`` counts learning steps (0 for the rule sub-tasks); ``ticks`` control periods.
    """

    subtask: Subtask
    steps: int
    ticks: int
    outcome: str
    episode: int
    """The whole-task episode this sub-task episode belongs to."""


class TaskConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Step limits of the learned sub-tasks (learning steps per sub-task episode)."""

    approach_max_steps: int = 500
    turn_max_steps: int = 100

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            if getattr(self, name) < 1:
                raise ValueError(f"TaskConfig.{name} must be >= 1, got {getattr(self, name)}")


class BoxPushTask:
    """Search, approach (learned), turn (learned) and push, one control tick at a time."""

    def __init__(
        self,
        approach_agent: Agent,
        turn_agent: Agent,
        *,
        config: TaskConfig | None = None,
        perception: Perception | None = None,
        executor: PrimitiveExecutor | None = None,
        search: SearchRule | None = None,
        push: PushRule | None = None,
        on_step: Callable[[Transition], None] | None = None,
        on_episode: Callable[[EpisodeEnd], None] | None = None,
    ) -> None:
        self.config = config or TaskConfig()
        self.perception = perception or Perception()
        self.discretiser: Discretiser = self.perception.discretiser
        self.executor = executor or PrimitiveExecutor()
        self.search = search or SearchRule(self.executor)
        self.push = push or PushRule(self.executor)
        self.agents = {Subtask.APPROACH: approach_agent, Subtask.TURN: turn_agent}
        self.on_step = on_step
        self.on_episode = on_episode
        self.subtask = Subtask.SEARCH
        self.episode = 0
        self.paused = False
        self.pause_reason = ""
        self.state = -1
        """The last full state id (0..431) read at a learning-step boundary; -1 before any."""
        self.action = -1
        """The primitive running now; -1 when none."""
        self.steps = 0
        """Learning steps of the current sub-task episode."""
        self._ticks = 0
        self._relocalising = False
        """Whether approach is searching between two steps (its estimates went stale)."""
        self._looked = False
        """Whether approach has looked around since its last primitive began (with
        ``search.bounded_look``: at most one look per learning step)."""
        self._pending: tuple[int, int, int] | None = None
        """The running step: its local state, action and full state id."""

    @property
    def needs_sonar(self) -> bool:
        """Whether :meth:`tick` uses a sonar scan this tick: a guarded drive, or a push while
        the perception checks the odometry against the sonars (a runner that scans only on
        demand asks this before each tick)."""
        if self.executor.needs_sonar:
            return True
        return (
            self.subtask is Subtask.PUSH
            and self.perception.config.stall_aware
            and self.executor.guard is not None
        )

    @property
    def done(self) -> bool:
        """Whether the estimated box is in the goal (the task episode is over)."""
        return self.subtask is Subtask.DONE

    def reset(self) -> None:
        """Start a new task episode in a new scene: forget the objects, search again."""
        if self.subtask is not Subtask.DONE and self.subtask is not Subtask.SEARCH:
            self._end_episode("interrupted", learn=False)
        self.perception.reset()
        self.episode += 1
        self._enter(Subtask.SEARCH)

    def pause(self, reason: str) -> None:
        """Stop commanding and learning (stale sensors): the running sub-task is interrupted.

        The running primitive is dropped without a transition, and the sub-task episode is
        reported as "interrupted" so counts can leave it out.
        """
        if self.paused:
            return
        self.paused, self.pause_reason = True, reason
        if self.subtask is Subtask.DONE:
            return
        if self.subtask is not Subtask.SEARCH:
            self._end_episode("interrupted", learn=False)
        self._enter(Subtask.SEARCH)

    def resume(self) -> None:
        """Command again; the task re-localises (search) and starts a fresh sub-task episode."""
        self.paused, self.pause_reason = False, ""

    def tick(self, odom: Odometry, blobs: BlobList | None, sonar: SonarScan | None) -> CmdVel:
        """Fuse this tick's sensors and return the velocity command for it."""
        if self.paused or self.subtask is Subtask.DONE:
            return _stop(odom)
        if not self.needs_sonar:  # read only when needed, as a runner scanning on demand does
            sonar = None
        guard = self.executor.guard
        odom = self.perception.update(odom, blobs, sonar, guard.geometry if guard else None)
        self._ticks += 1
        if self.subtask is Subtask.SEARCH:
            command = self.search.update(odom, self.perception, sonar)
            if not self.search.done:
                return command
            self._end_episode("goal", learn=False)
            self._enter(Subtask.APPROACH)
        if self.subtask is Subtask.PUSH:
            return self._push(odom, sonar)
        return self._learned(odom, sonar)

    # -- sub-tasks --------------------------------------------------------------------------

    def _learned(self, odom: Odometry, sonar: SonarScan | None) -> CmdVel:
        """approach/turn: run the primitive; at its end record the step and choose the next
        (after a search, when approach's estimates have gone stale: ``search.relocalise``)."""
        if not self.executor.done:
            return self.executor.update(odom, sonar)
        if self._relocalising:
            command = self.search.update(odom, self.perception, sonar)
            if not self.search.done:
                return command
            self._relocalising = False
            self._looked = True
        for _ in range(len(Subtask)):  # an episode may end at once and hand over
            subtask = self.subtask
            if subtask not in self.agents:
                return self._push(odom, sonar) if subtask is Subtask.PUSH else _stop(odom)
            previous = self.state if subtask is Subtask.TURN else None
            state = self.perception.state(odom, previous)
            local = self._local(subtask, state)
            self.state = state
            if self._pending is not None:
                if self._finish_step(subtask, local, state):
                    continue
            else:
                _, terminated = self._outcome(subtask, state, None)
                if terminated:  # already there at the start: an episode of no steps
                    self._hand_over(subtask, state, self._ending(subtask, state), learn=False)
                    continue
            if self._stale(subtask, odom):
                self._relocalising = True
                self.search.reset(return_to=odom.theta)
                return self.search.update(odom, self.perception, sonar)
            action = int(self.agents[subtask].act(local))
            self._pending = (local, action, state)
            self._looked = False
            self.action = action
            self.executor.start(action, odom)
            return self.executor.update(odom, sonar)
        return _stop(odom)

    def _finish_step(self, subtask: Subtask, local: int, state: int) -> bool:
        """Report the finished primitive; True when it ended the sub-task episode."""
        assert self._pending is not None
        s, a, previous = self._pending
        self._pending = None
        self.action = -1
        reward, terminated = self._outcome(subtask, state, previous)
        self.agents[subtask].observe(s, a, reward, local, terminated)
        self.steps += 1
        if self.on_step is not None:
            self.on_step(Transition(subtask, s, a, reward, local, terminated))
        if terminated:
            self._hand_over(subtask, state, self._ending(subtask, state), learn=True)
            return True
        limit = (
            self.config.approach_max_steps
            if subtask is Subtask.APPROACH
            else self.config.turn_max_steps
        )
        if self.steps >= limit:
            self._hand_over(subtask, state, "truncated", learn=True)
            return True
        return False

    def _hand_over(self, subtask: Subtask, state: int, outcome: str, *, learn: bool) -> None:
        """End the sub-task episode and enter the sub-task that follows ``outcome``."""
        self._end_episode(outcome, learn=learn)
        if subtask is Subtask.APPROACH:
            self._enter(Subtask.TURN if outcome == "goal" else Subtask.APPROACH)
        elif outcome == "goal":
            self._enter(Subtask.PUSH)
        else:
            in_a = self.discretiser.in_region_a(state)
            self._enter(Subtask.TURN if in_a else Subtask.APPROACH)

    def _push(self, odom: Odometry, sonar: SonarScan | None) -> CmdVel:
        command = self.push.update(odom, self.perception, sonar)
        if self.push.outcome is PushOutcome.SUCCESS:
            self._end_episode("goal", learn=False)
            self._enter(Subtask.DONE)
        elif self.push.outcome in (PushOutcome.FAILED, PushOutcome.STAGED):
            # The box has moved and the goal was out of sight: localise both again (after a
            # stage both were just seen, so the search ends at once and approach follows).
            self._end_episode(self.push.outcome.value, learn=False)
            self._enter(Subtask.SEARCH)
        return command

    # -- bookkeeping --------------------------------------------------------------------------

    def _outcome(self, subtask: Subtask, state: int, previous: int | None) -> tuple[float, bool]:
        """Reward and termination of landing in ``state`` (from ``previous``, full ids)."""
        if subtask is Subtask.APPROACH:
            return self.discretiser.approach_outcome(state, previous)
        return self.discretiser.turn_outcome(state, previous)

    def _stale(self, subtask: Subtask, odom: Odometry) -> bool:
        """Whether approach should search again before its next step (``search.relocalise``)."""
        return (
            subtask is Subtask.APPROACH
            and not (self.search.config.bounded_look and self._looked)
            and self.search.look_needed(odom, self.perception)
        )

    def _ending(self, subtask: Subtask, state: int) -> str:
        """The outcome of a learned sub-task that terminated in ``state``: approach ends only
        in "A" (the goal); turn in "A" facing the goal, or failed by leaving "A"."""
        if subtask is Subtask.APPROACH or self.discretiser.in_region_a(state):
            return "goal"
        return "failed"

    def _local(self, subtask: Subtask, state: int) -> int:
        return state if subtask is Subtask.APPROACH else self.discretiser.turn_index(state)

    def _enter(self, subtask: Subtask) -> None:
        self.subtask = subtask
        self.steps = 0
        self._ticks = 0
        self._pending = None
        self._relocalising = False
        self._looked = False
        self.action = -1
        self.executor.stop()
        if subtask is Subtask.SEARCH:
            self.search.reset()
        elif subtask is Subtask.PUSH:
            self.push.reset()

    def _end_episode(self, outcome: str, *, learn: bool) -> None:
        agent = self.agents.get(self.subtask)
        if learn and agent is not None:
            agent.end_episode()
        if self.on_episode is not None:
            self.on_episode(
                EpisodeEnd(self.subtask, self.steps, self._ticks, outcome, self.episode)
            )


def _stop(odom: Odometry) -> CmdVel:
    return CmdVel(linear=0.0, angular=0.0, tick=odom.tick, stamp=odom.stamp)
