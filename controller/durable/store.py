"""Durable learning: a learner whose every transition survives a crash, restored on start.

A learner directory holds ``journal.sqlite`` (every transition and episode end, see
:mod:`controller.durable.journal`) and ``snapshot-<seq>.snap`` files (the learner after row
``seq``, see :mod:`controller.durable.snapshot`). The learner's state after row ``n`` is
*defined* as: a fresh learner, with rows 1..n applied in order and the RNG state of row ``n``.
A snapshot is a shortcut to it; restoring is "newest intact snapshot, then replay the rows
after its ``seq``" (or replay from row 1 if every snapshot is damaged), which equals the
learner that never stopped because applying a row (``observe``, ``end_episode``) is
deterministic and the RNG state travels with every row.

How the controller node uses :class:`DurableLearner` (one per learned sub-task, each in its
own directory ``<state.dir>/<subtask>``, spec from ``Deployment.agent_spec(subtask)``)::

    with DurableLearner(state_dir / "approach", spec, snapshot_every=10) as learner:
        # learner.progress says where it stopped: steps, episodes, an open episode's last step
        a = learner.act(s)                # choose; nothing is recorded yet
        ...run primitive a to completion, observe s_next, reward, terminated...
        learner.record_step(s, a, r, s_next, terminated)   # learned AND durable on return
        a = learner.act(s_next)           # only now the next action
        ...
        learner.end_episode()             # goal, failure or truncation; snapshots every N
    # leaving the block (SIGTERM path) snapshots and closes; a crash loses nothing either

A DurableLearner has the agent methods :class:`~controller.task.behaviour.BoxPushTask` calls
(``act``, ``observe`` = ``record_step``, ``end_episode``), so the task takes it in place of a
bare agent: ``BoxPushTask(approach_learner, turn_learner, ...)``, whose step order (observe
the transition, then act) is exactly the durable order.

"Acted on" means a transition whose outcome chose the next action: since ``record_step``
commits before the next ``act``, no such transition is ever lost. A primitive interrupted by
a crash has no outcome and is not a transition; after the restart the learner draws its
next action from the RNG state of the last row, as if the interrupted choice never happened.

One writer per directory: a DurableLearner holds the directory's writer lock
(:mod:`controller.durable.lock`) from open to close, and a second one is refused at once with
a :class:`StateLocked` naming the holder. Opening checks the newest snapshot and the journal
(:mod:`controller.durable.repair`): a damaged journal is set aside, rebuilt from the rows that
still verify, and the restore goes on from the last good snapshot with a warning saying how
many rows were lost (:attr:`RestoreReport.repair`).

Not thread-safe: one thread (the controller loop) calls a learner.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from controller.durable.errors import StateError
from controller.durable.journal import Journal, Kind, Record
from controller.durable.lock import DirectoryLock
from controller.durable.repair import (
    JOURNAL_NAME,
    Repair,
    diagnose,
    finish_interrupted,
    rebuilt_copy,
    repair,
)
from controller.durable.snapshot import Snapshot, SnapshotStore, is_snapshot_name
from controller.learning import Agent, agent_from_state, decode_state, encode_state, make_agent

log = logging.getLogger(__name__)


class AgentSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How the learner of a directory is built: the arguments of
    :func:`controller.learning.make_agent`. Stored in the journal, so a directory can be
    restored (``sspql state show|export``) without the deployment file, and a deployment whose
    learner differs from the stored one is refused instead of silently mixing experience."""

    name: str
    n_states: int
    n_actions: int
    seed: int = 0
    goal_states: list[int] | None = None
    params: dict[str, Any] = {}

    def build(self) -> Agent:
        """A fresh learner (ValueError/TypeError from the registry on a bad spec)."""
        return make_agent(self.name, self.n_states, self.n_actions, seed=self.seed,
                          goal_states=self.goal_states, **self.params)


@dataclass(frozen=True, slots=True)
class Progress:
    """Where learning stands after the newest journal row.

    ``episode_steps`` counts steps since the last episode end (0 between episodes);
    ``last_step`` is the newest step row while its episode is still open (the caller decides
    whether an interrupted episode goes on or ends), else None.
    """

    seq: int
    steps: int
    episodes: int
    episode_steps: int
    last_step: Record | None


@dataclass(frozen=True, slots=True)
class RestoreReport:
    """How a learner was rebuilt: from which snapshot, how many rows replayed, in how long."""

    snapshot: Path | None
    snapshot_seq: int
    replayed: int
    seconds: float
    repair: Repair | None = None
    """The damaged journal this restore came back from (None: the journal was whole)."""


@dataclass(slots=True)
class Restored:
    """A learner rebuilt from a directory, with its progress and how it was rebuilt."""

    spec: AgentSpec
    agent: Agent
    progress: Progress
    report: RestoreReport
    rng: str
    """The RNG state (JSON) after the newest row: what a snapshot at ``progress.seq`` holds."""
    lost: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    """Ranges of journal numbers lost to damage (:attr:`Journal.lost`)."""


def encode_agent(agent: Agent) -> np.ndarray:
    """The learner's complete state in its own file format, as a byte array for a snapshot."""
    return np.frombuffer(encode_state(agent.state_dict()), dtype=np.uint8)


def decode_agent(data: np.ndarray) -> Agent:
    """The learner :func:`encode_agent` stored (ValueError if it is not one)."""
    return agent_from_state(decode_state(data.tobytes()))


def rng_state(agent: Agent) -> str:
    """The learner's RNG state as JSON text (what each journal row carries)."""
    return json.dumps(agent.rng_state)


def set_rng_state(agent: Agent, state: str) -> None:
    """Restore an RNG state saved by :func:`rng_state`."""
    agent.rng_state = json.loads(state)


def is_learner_dir(directory: Path) -> bool:
    """True if ``directory`` holds a learner journal or snapshot."""
    if (directory / JOURNAL_NAME).is_file():
        return True
    return directory.is_dir() and any(is_snapshot_name(p.name) for p in directory.iterdir())


def learner_dirs(state_dir: Path) -> Iterator[Path]:
    """The learner directories of a state directory: itself if it is one, else its
    sub-directories that are (one per learned sub-task), in name order."""
    if is_learner_dir(state_dir):
        yield state_dir
    elif state_dir.is_dir():
        yield from (d for d in sorted(state_dir.iterdir()) if is_learner_dir(d))


def stored_spec(journal: Journal) -> AgentSpec | None:
    """The learner spec a journal was written with (None for a new journal)."""
    text = journal.meta("spec")
    if text is None:
        return None
    try:
        return msgspec.json.decode(text, type=AgentSpec)
    except msgspec.DecodeError as error:
        raise StateError(f"{journal.path}: the stored learner spec is unreadable "
                         f"({error})") from None


def restore(journal: Journal, snapshot: Snapshot | None, spec: AgentSpec) -> Restored:
    """Rebuild the learner of ``spec`` after the newest row of ``journal``, starting from
    ``snapshot`` (the newest intact one) when there is one."""
    started = time.perf_counter()
    if snapshot is not None and snapshot.seq > journal.last_seq:
        raise StateError(
            f"{snapshot.path} covers row {snapshot.seq} but {journal.path} ends at row "
            f"{journal.last_seq}: the journal was truncated or replaced; restore it or run "
            f"`sspql state reset {journal.path.parent}`"
        )
    if snapshot is not None:
        if snapshot.meta.get("spec") != msgspec.to_builtins(spec):
            raise StateError(f"{snapshot.path} was written by another learner spec")
        agent = decode_agent(snapshot.arrays["agent"])
        seq0, rng = snapshot.seq, str(snapshot.meta["rng"])
        steps, episodes = int(snapshot.meta["steps"]), int(snapshot.meta["episodes"])
        episode_steps = int(snapshot.meta["episode_steps"])
    else:
        agent = spec.build()
        seq0, rng, steps, episodes, episode_steps = 0, rng_state(agent), 0, 0, 0
    replayed = 0
    last_step: Record | None = None
    for record in journal.records(after=seq0):
        if record.kind is Kind.STEP:
            assert record.state is not None and record.action is not None
            assert record.reward is not None and record.next_state is not None
            agent.observe(record.state, record.action, record.reward, record.next_state,
                          bool(record.terminated))
            steps += 1
            episode_steps += 1
            last_step = record
        else:
            agent.end_episode()
            episodes += 1
            episode_steps = 0
            last_step = None
        rng = record.rng
        replayed += 1
    if last_step is None and episode_steps:
        last_step = _last_step(journal)
    set_rng_state(agent, rng)
    progress = Progress(journal.last_seq, steps, episodes, episode_steps, last_step)
    report = RestoreReport(snapshot.path if snapshot else None, seq0, replayed,
                           time.perf_counter() - started)
    return Restored(spec, agent, progress, report, rng, list(journal.lost))


def _last_step(journal: Journal) -> Record | None:
    """The newest row if it is a step (an open episode whose steps all precede the snapshot)."""
    after = max(journal.last_seq - 1, 0)
    newest = next(journal.records(after=after), None)
    return newest if newest is not None and newest.kind is Kind.STEP else None


def _restore_read_only(journal: Journal, snapshot: Snapshot | None, directory: Path) -> Restored:
    spec = stored_spec(journal)
    if spec is None:
        raise StateError(f"{directory}: the journal names no learner spec")
    return restore(journal, snapshot, spec)


def open_read_only(directory: Path) -> Restored:
    """Restore a learner directory without writing to it or creating any file in it (for
    ``sspql state show|export``). Every row's checksum is checked (the controller checks
    those it replays); a damaged journal is rebuilt in a temporary directory, so the result is
    what the controller would restore; ``report.repair`` says what it cost."""
    snapshot = SnapshotStore(directory).load_latest()
    seq = snapshot.seq if snapshot is not None else 0
    problem = diagnose(directory / JOURNAL_NAME, seq, every_row=True)
    if problem is None:
        with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
            return _restore_read_only(journal, snapshot, directory)
    spec = None if snapshot is None else msgspec.json.encode(snapshot.meta.get("spec")).decode()
    with (rebuilt_copy(directory, seq, spec, problem) as (copy, repaired),
          Journal(copy, read_only=True) as journal):
        restored = _restore_read_only(journal, snapshot, directory)
    restored.report = dataclasses.replace(restored.report, repair=repaired)
    return restored


class DurableLearner:
    """A learner whose transitions are journaled before the next action and which resumes
    where it stopped (see the module docstring for the calling sequence)."""

    def __init__(
        self,
        directory: Path | str,
        spec: AgentSpec,
        *,
        snapshot_every: int = 10,
        keep_snapshots: int = 2,
    ) -> None:
        """Open or create the learner directory and restore its learner.

        ``snapshot_every``: write a snapshot after every this many episodes (>= 1).
        Raises :class:`StateError` when the directory holds another learner's experience.
        """
        if snapshot_every < 1:
            raise ValueError(f"snapshot_every must be >= 1, got {snapshot_every}")
        self.directory = Path(directory)
        self.snapshot_every = snapshot_every
        self._snapshots = SnapshotStore(self.directory, keep=keep_snapshots)
        self._lock = DirectoryLock(self.directory)  # creates the directory; StateLocked if held
        try:
            self._journal, snapshot, repaired = self._open_checked(spec)
        except BaseException:
            self._lock.close()
            raise
        try:
            stored = stored_spec(self._journal)
            if stored is None:
                self._journal.set_meta("spec", msgspec.json.encode(spec).decode())
            elif stored != spec:
                raise StateError(
                    f"{self.directory} holds the experience of learner {stored}, but the "
                    f"configuration asks for {spec}: point state_dir elsewhere or run "
                    f"`sspql state reset {self.directory}`"
                )
            restored = restore(self._journal, snapshot, spec)
        except BaseException:
            self.close()
            raise
        self.spec = spec
        self.agent = restored.agent
        self.report = dataclasses.replace(restored.report, repair=repaired)
        """How this learner was restored (snapshot, rows replayed, seconds)."""
        self._rng = restored.rng
        p = restored.progress
        self._steps, self._episodes, self._episode_steps = p.steps, p.episodes, p.episode_steps
        self._last_step = p.last_step
        self._snapshot_seq = restored.report.snapshot_seq
        if restored.report.replayed:
            log.info("%s: restored from %s + %d journal rows in %.3f s (%d steps, %d episodes)",
                     self.directory, restored.report.snapshot or "no snapshot",
                     restored.report.replayed, restored.report.seconds, p.steps, p.episodes)

    def _open_checked(self, spec: AgentSpec) -> tuple[Journal, Snapshot | None, Repair | None]:
        """The journal (repaired first if damaged, with a warning), the newest intact
        snapshot, and the repair if there was one."""
        self._snapshots.remove_temporaries()
        finish_interrupted(self.directory)
        snapshot = self._snapshots.load_latest()
        seq = snapshot.seq if snapshot is not None else 0
        problem = diagnose(self.directory / JOURNAL_NAME, seq)
        repaired = None
        if problem is not None:
            repaired = repair(self.directory, seq, msgspec.json.encode(spec).decode(), problem)
            log.warning("%s: %s; learning goes on", self.directory, repaired.describe())
        return Journal(self.directory / JOURNAL_NAME), snapshot, repaired

    @property
    def progress(self) -> Progress:
        """Steps, episodes and the open episode's last step, as of the newest journal row."""
        return Progress(self._journal.last_seq, self._steps, self._episodes,
                        self._episode_steps, self._last_step)

    def act(self, s: int) -> int:
        """The learner's (exploring) choice in state ``s``; record its outcome before the next."""
        return self.agent.act(s)

    def greedy(self, s: int) -> int:
        """The learned policy's action in ``s`` (no exploration)."""
        return self.agent.greedy(s)

    def record_step(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> int:
        """Learn the transition and journal it; it is durable when this returns. Returns its
        sequence number. A transition the learner refuses (ValueError/TypeError) is not
        journaled; a :class:`JournalError` means the disk failed: stop the robot."""
        self.agent.observe(s, a, r, s_next, terminated)
        self._rng = rng_state(self.agent)
        record = self._journal.append_step(s, a, r, s_next, terminated, self._rng)
        self._steps += 1
        self._episode_steps += 1
        self._last_step = record
        return record.seq

    def record_steps(self, steps: Sequence[tuple[int, int, float, int, bool]]) -> list[int]:
        """Learn several transitions ``(s, a, r, s_next, terminated)`` in order and journal
        them in one transaction (one fsync; e.g. a fleet member's, :mod:`controller.fleet`):
        durable together when this returns. Their sequence numbers."""
        for s, a, r, s_next, terminated in steps:
            self.agent.observe(s, a, r, s_next, terminated)
        self._rng = rng_state(self.agent)
        records = self._journal.append_steps(steps, self._rng)
        if records:
            self._steps += len(records)
            self._episode_steps += len(records)
            self._last_step = records[-1]
        return [record.seq for record in records]

    def observe(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        """:meth:`record_step` under the learners' name, so a DurableLearner is a drop-in
        agent for :class:`controller.task.behaviour.BoxPushTask`."""
        self.record_step(s, a, r, s_next, terminated)

    def end_episode(self) -> None:
        """End the episode (the learner replans) and journal it; snapshot every
        ``snapshot_every`` episodes."""
        self.agent.end_episode()
        self._rng = rng_state(self.agent)
        self._journal.append_episode_end(self._rng)
        self._episodes += 1
        self._episode_steps = 0
        self._last_step = None
        if self._episodes % self.snapshot_every == 0:
            self.snapshot()

    def snapshot(self) -> Path | None:
        """Snapshot the learner as of the newest row (None if no row since the last one)."""
        seq = self._journal.last_seq
        if seq == self._snapshot_seq and self._snapshots.paths():
            return None
        meta = {
            "spec": msgspec.to_builtins(self.spec),
            "steps": self._steps,
            "episodes": self._episodes,
            "episode_steps": self._episode_steps,
            "rng": self._rng,
            "wall_time": time.time(),
        }
        path = self._snapshots.write(seq, meta, {"agent": encode_agent(self.agent)})
        self._snapshot_seq = seq
        return path

    def close(self) -> None:
        """Close the journal (every recorded row is already durable) and release the lock."""
        try:
            self._journal.close()
        finally:
            self._lock.close()

    def __enter__(self) -> DurableLearner:
        return self

    def __exit__(self, kind: type[BaseException] | None, *exc: object) -> None:
        """Snapshot (a faster next start) unless leaving on an error, then close."""
        try:
            if kind is None:
                self.snapshot()
        finally:
            self.close()


