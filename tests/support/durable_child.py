"""A learner process for the SIGKILL test: SSPQL on the chain of SPEC Fig. 3, journaled.

``python -m support.durable_child DIR STEPS`` (in ``tests/``) learns until ``STEPS``
transitions are in the journal of ``DIR``, resuming from whatever a killed predecessor left
there, then snapshots and prints ``done``. It prints ``ready <steps>`` once restored, so the
test kills it while it learns rather than while Python starts.

The chain's randomness for the ``k``-th transition is drawn from a generator seeded with
``(SEED, k)``, so a run that was killed and resumed meets exactly the outcomes a run that never
stopped meets, and the two learners can be compared bit for bit. :func:`learn` is the one loop
both runs use; :class:`MemoryLearner` is the never-stopped reference without any journal.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Protocol

import numpy as np

from controller.durable import AgentSpec, DurableLearner
from controller.durable.journal import Record
from controller.learning import Agent
from support.learning import CHAIN_MOVES

SEED = 20070
N_STATES = 5
START, GOAL = 0, 4
EPISODE_LIMIT = 20
"""Steps after which an episode is truncated."""

SPEC = AgentSpec("sspql", N_STATES, 4, seed=11, goal_states=[GOAL],
                 params={"alpha": 0.8, "gamma": 0.8, "epsilon": 0.2})

_MOVES = {a: tuple((d, n / 10) for d, n in moves if d) for a, moves in CHAIN_MOVES.items()}
"""SPEC Fig. 3 as probabilities of each move (the chain stays put with what is left)."""


def chain_step(s: int, a: int, k: int) -> tuple[int, float, bool]:
    """Outcome (next state, reward, terminated) of the ``k``-th transition of the run."""
    u = float(np.random.default_rng([SEED, k]).random())
    move = 0
    for delta, p in _MOVES[a]:
        if u < p:
            move = delta
            break
        u -= p
    s_next = min(max(s + move, 0), N_STATES - 1)
    return s_next, float(s_next == GOAL), s_next == GOAL


class Learner(Protocol):
    """What :func:`learn` drives: a DurableLearner, or the in-memory reference."""

    def act(self, s: int) -> int: ...

    def record_step(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> int: ...

    def end_episode(self) -> None: ...

    @property
    def steps(self) -> int: ...

    @property
    def open_step(self) -> tuple[int, int, bool] | None:
        """(steps in the open episode, its last next state, terminated), None between."""


class Durable:
    """:class:`DurableLearner` seen through :class:`Learner`."""

    def __init__(self, learner: DurableLearner) -> None:
        self.learner = learner
        self.act = learner.act
        self.record_step = learner.record_step
        self.end_episode = learner.end_episode

    @property
    def steps(self) -> int:
        return self.learner.progress.steps

    @property
    def open_step(self) -> tuple[int, int, bool] | None:
        progress = self.learner.progress
        last: Record | None = progress.last_step
        if last is None:
            return None
        assert last.next_state is not None
        return progress.episode_steps, last.next_state, bool(last.terminated)


class MemoryLearner:
    """The learner that never stops: a plain agent and the list of its transitions."""

    def __init__(self) -> None:
        self.agent: Agent = SPEC.build()
        self.transitions: list[tuple[int, int, float, int, bool]] = []
        self._episode: list[tuple[int, int, float, int, bool]] = []

    def act(self, s: int) -> int:
        return self.agent.act(s)

    def record_step(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> int:
        self.agent.observe(s, a, r, s_next, terminated)
        self.transitions.append((s, a, r, s_next, terminated))
        self._episode.append(self.transitions[-1])
        return len(self.transitions)

    def end_episode(self) -> None:
        self.agent.end_episode()
        self._episode = []

    @property
    def steps(self) -> int:
        return len(self.transitions)

    @property
    def open_step(self) -> tuple[int, int, bool] | None:
        if not self._episode:
            return None
        _, _, _, s_next, terminated = self._episode[-1]
        return len(self._episode), s_next, terminated


def learn(learner: Learner, total_steps: int) -> None:
    """Learn until ``total_steps`` transitions; resumes an open episode where it stands."""
    while True:
        open_step = learner.open_step
        if open_step is not None and (open_step[2] or open_step[0] >= EPISODE_LIMIT):
            learner.end_episode()
            continue
        if learner.steps >= total_steps:
            return
        s = START if open_step is None else open_step[1]
        a = learner.act(s)
        s_next, r, terminated = chain_step(s, a, learner.steps)
        learner.record_step(s, a, r, s_next, terminated)


def main(argv: list[str]) -> int:
    directory, total = Path(argv[0]), int(argv[1])
    with DurableLearner(directory, SPEC, snapshot_every=3) as learner:
        print("ready", learner.progress.steps, flush=True)
        learn(Durable(learner), total)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
