"""Real time: the command for a sample goes out before the learning step it sets off.

A learning step (the learner's ``observe`` with its journal fsync, ``act``, ``end_episode``
with its snapshot, a replan every few steps) happens inside ``BoxPushTask.tick`` at the tick a
primitive ends, and its action decides the next primitive's command. On the robot that
command must not wait for it: a sample's command is due at once, whatever learning follows.
:class:`AnswerFirst` wraps a learner so that its first learning call of a tick calls
``before`` first, where the controller sends that sample's command at once: zero velocity,
the command of a primitive that has ended (the next one is not chosen yet); the step then
runs, and the new primitive's first command follows as a second command for the sample. The
robot stands still for the step (milliseconds) instead of being driven by a stale command.

Lockstep does not use it: there the base steps on a tick's first command, so a tick must
have exactly one, the task's own (same seed, same run).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from controller.task import Agent, Subtask


class AnswerFirst:
    """``agent`` with ``before()`` called ahead of each of its learning calls (``observe``,
    ``act``, ``end_episode``); any other attribute (Q table, plan, model, progress) is the
    agent's own, for the recorders."""

    def __init__(self, agent: Agent, before: Callable[[], None]) -> None:
        self.agent = agent
        self._before = before

    def act(self, s: int) -> int:
        self._before()
        return self.agent.act(s)

    def observe(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        self._before()
        self.agent.observe(s, a, r, s_next, terminated)

    def end_episode(self) -> None:
        self._before()
        self.agent.end_episode()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.agent, name)


def answer_first(agents: dict[Subtask, Agent], before: Callable[[], None]) -> None:
    """Wrap each of a task's ``agents`` (``BoxPushTask.agents``, in place) in
    :class:`AnswerFirst` calling ``before``."""
    for subtask, agent in list(agents.items()):
        agents[subtask] = AnswerFirst(agent, before)


def unwrap(agent: object) -> object:
    """The learner inside an :class:`AnswerFirst` (``agent`` itself if it is not one)."""
    return agent.agent if isinstance(agent, AnswerFirst) else agent
