"""The fleet ledger: what a member holds of every origin's transitions, durable beside its
learners (``<state.dir>/fleet.sqlite``; in memory when learning is).

Per origin (the member itself included) it keeps ``high``, the number of that origin's
transitions held (always 1..``high``, never with a gap: out-of-order batches wait, see
:mod:`controller.fleet.member`), and their counts ``(sub-task, s, a, s') -> n, reward sum,
terminations``: what a snapshot serves and what a late joiner's difference is taken against.

Exactness across a crash: a batch's ledger transaction also holds the learner journal numbers
its transitions are about to get (``planned``); the learners' journals are written after it.
On open, :meth:`Ledger.pending` gives the planned rows past each learner's newest journal row:
exactly the transitions the ledger counted but the learner had not journaled yet, which the
member then applies (nothing lost, nothing twice). SQLite in WAL mode with ``synchronous=FULL``,
like the learners' journals.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from controller.durable import JournalError
from controller.fleet.messages import CountRow, SharedStep

LEDGER_NAME = "fleet.sqlite"
"""The ledger's file name inside the state directory."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS marks (origin TEXT PRIMARY KEY, high INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS counts (
    origin TEXT NOT NULL, subtask INTEGER NOT NULL, s INTEGER NOT NULL, a INTEGER NOT NULL,
    s_next INTEGER NOT NULL, n INTEGER NOT NULL, reward_sum REAL NOT NULL,
    terminated INTEGER NOT NULL, PRIMARY KEY (origin, subtask, s, a, s_next));
CREATE TABLE IF NOT EXISTS planned (
    subtask INTEGER NOT NULL, jseq INTEGER NOT NULL, s INTEGER NOT NULL, a INTEGER NOT NULL,
    r REAL NOT NULL, s_next INTEGER NOT NULL, terminated INTEGER NOT NULL,
    PRIMARY KEY (subtask, jseq));
"""

_UPSERT = """
INSERT INTO counts (origin, subtask, s, a, s_next, n, reward_sum, terminated)
VALUES (?, ?, ?, ?, ?, ?, ?, ?)
ON CONFLICT (origin, subtask, s, a, s_next) DO UPDATE SET
    n = n + excluded.n, reward_sum = reward_sum + excluded.reward_sum,
    terminated = terminated + excluded.terminated
"""

Part = tuple[str, int, Sequence[CountRow]]
"""Counts of one origin's transitions and the number held of it after them."""

Key = tuple[int, int, int, int]
"""``(sub-task, s, a, s')`` of a count."""


@dataclass(slots=True)
class Count:
    """Transitions of one key: how many, their reward sum, how many terminated."""

    n: int = 0
    reward_sum: float = 0.0
    terminated: int = 0


@dataclass(frozen=True, slots=True)
class Planned:
    """A transition that is to be journal row ``jseq`` of sub-task ``subtask``'s learner."""

    subtask: int
    jseq: int
    step: SharedStep


class Ledger:
    """Counts and marks per origin, in memory and (with a path) in SQLite."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        try:
            self._db = sqlite3.connect(":memory:" if path is None else path,
                                       isolation_level=None, check_same_thread=False)
            if path is not None:
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
            self.high: dict[str, int] = dict(self._db.execute("SELECT origin, high FROM marks"))
            """Transitions held of each origin (numbered 1..high)."""
            self.counts: dict[str, dict[Key, Count]] = {}
            """Their counts, per origin."""
            for origin, *key, n, reward_sum, terminated in self._db.execute(
                    "SELECT origin, subtask, s, a, s_next, n, reward_sum, terminated FROM counts"):
                self.counts.setdefault(origin, {})[tuple(key)] = Count(n, reward_sum, terminated)
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{path}: {error}") from error

    def pending(self, journaled: dict[int, int]) -> list[Planned]:
        """Planned rows past ``journaled[subtask]`` (each learner's newest journal row), in
        journal order per sub-task: counted here, not yet learned."""
        rows = self._db.execute(
            "SELECT subtask, jseq, s, a, r, s_next, terminated FROM planned ORDER BY subtask, jseq")
        return [Planned(subtask, jseq, SharedStep(subtask, s, a, r, s_next, bool(term)))
                for subtask, jseq, s, a, r, s_next, term in rows
                if jseq > journaled.get(subtask, 0)]

    def add(self, parts: Sequence[Part], planned: Iterable[Planned] = ()) -> None:
        """Count each part's rows for its origin, now held up to its ``high``, with the
        learner journal rows they are about to become; one durable transaction (the previous
        one's planned rows go: its learner rows are written by now)."""
        try:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute("DELETE FROM planned")
            for origin, high, rows in parts:
                self._db.executemany(_UPSERT, [(origin, r.subtask, r.s, r.a, r.s_next, r.n,
                                                r.reward_sum, r.terminated) for r in rows])
                self._db.execute("INSERT OR REPLACE INTO marks (origin, high) VALUES (?, ?)",
                                 (origin, high))
            self._db.executemany(
                "INSERT INTO planned (subtask, jseq, s, a, r, s_next, terminated) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                [(p.subtask, p.jseq, p.step.s, p.step.a, p.step.r, p.step.s_next,
                  int(p.step.terminated)) for p in planned])
            self._db.execute("COMMIT")
        except sqlite3.DatabaseError as error:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise JournalError(f"{self.path}: write failed: {error}") from error
        for origin, high, rows in parts:
            self.high[origin] = high
            counts = self.counts.setdefault(origin, {})
            for r in rows:
                count = counts.setdefault((r.subtask, r.s, r.a, r.s_next), Count())
                count.n += r.n
                count.reward_sum += r.reward_sum
                count.terminated += r.terminated

    def rows(self, origin: str) -> Iterator[CountRow]:
        """The counts held of ``origin``, in key order."""
        for key, c in sorted(self.counts.get(origin, {}).items()):
            yield CountRow(*key, n=c.n, reward_sum=c.reward_sum, terminated=c.terminated)

    def close(self) -> None:
        """Close the database (every transaction is already durable)."""
        self._db.close()


def step_rows(steps: Iterable[SharedStep]) -> list[CountRow]:
    """Transitions as count rows, one per step (the ledger adds them up)."""
    return [CountRow(s.subtask, s.s, s.a, s.s_next, 1, s.r, int(s.terminated)) for s in steps]


def difference(theirs: Iterable[CountRow], mine: dict[Key, Count]) -> list[CountRow] | None:
    """The rows ``theirs`` holds beyond ``mine`` (both counts of one origin, theirs of more
    transitions), or None when theirs lacks something mine holds: then the two are not the
    same origin's history and the snapshot is not learned from."""
    seen: set[Key] = set()
    extra: list[CountRow] = []
    for row in theirs:
        key = (row.subtask, row.s, row.a, row.s_next)
        seen.add(key)
        have = mine.get(key, Count())
        n, terminated = row.n - have.n, row.terminated - have.terminated
        if n < 0 or terminated < 0 or terminated > n:
            return None
        if n:
            extra.append(CountRow(*key, n=n, reward_sum=row.reward_sum - have.reward_sum,
                                  terminated=terminated))
    if any(key not in seen and count.n for key, count in mine.items()):
        return None
    return extra


def replay(rows: Iterable[CountRow]) -> Iterator[SharedStep]:
    """Transitions that add up to ``rows``: ``n`` steps per row at its mean reward, the
    terminating ones first (how counts are learned: the learner's update, once per count)."""
    for row in rows:
        reward = row.reward_sum / row.n
        for i in range(row.n):
            yield SharedStep(row.subtask, row.s, row.a, reward, row.s_next, i < row.terminated)
