"""The experience journal: one SQLite row per transition and per episode end, durable on return.

SQLite in WAL mode with ``synchronous=FULL`` fsyncs the write-ahead log on every commit, so
when :meth:`Journal.append_step` returns, the row survives a kill or a power cut. Each row
carries a sequence number (1, 2, 3, ... without gaps; the primary key, so a row can never be
written twice) and the learner's RNG state *after* the row was applied: a learner restored
from a snapshot and this journal draws the same random numbers as one that never stopped.

The journal keeps the whole history (a robot makes a few transitions per second, so a year
is a few hundred MB at most): if every snapshot is lost the learner is rebuilt from row 1.
One writer at a time (the controller); readers (``sspql state show``) may open it read-only
while the controller runs.
"""

from __future__ import annotations

import enum
import sqlite3
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

SCHEMA_VERSION = 1
"""Bumped when the table layout changes; an older or newer journal is refused, not misread."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS journal (
    seq INTEGER PRIMARY KEY,
    kind INTEGER NOT NULL,
    state INTEGER,
    action INTEGER,
    reward REAL,
    next_state INTEGER,
    terminated INTEGER,
    rng TEXT NOT NULL,
    wall_time REAL NOT NULL
);
"""


class JournalError(RuntimeError):
    """The journal cannot be opened or written; the controller must stop, not act on."""


class Kind(enum.IntEnum):
    """What a journal row records."""

    STEP = 0
    EPISODE_END = 1


@dataclass(frozen=True, slots=True)
class Record:
    """One journal row. Step fields are None on an episode end; ``rng`` is the learner's RNG
    state (JSON text) after the row was applied; ``wall_time`` is Unix time (s) of the write."""

    seq: int
    kind: Kind
    state: int | None
    action: int | None
    reward: float | None
    next_state: int | None
    terminated: bool | None
    rng: str
    wall_time: float


class Journal:
    """Append-only transition log in one SQLite file (plus its ``-wal`` and ``-shm``)."""

    def __init__(self, path: Path | str, *, read_only: bool = False) -> None:
        """Open (creating unless ``read_only``) the journal at ``path``."""
        self.path = Path(path)
        self.read_only = read_only
        if read_only and not self.path.exists():
            raise JournalError(f"{self.path}: no journal here")
        try:
            self._db = (
                sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True,
                                isolation_level=None, check_same_thread=False)
                if read_only
                else sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            )
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: {error}") from error
        try:
            self.last_seq: int = self._prepare()
            """Sequence number of the newest row (0 when empty)."""
        except BaseException:
            self._db.close()
            raise

    def _prepare(self) -> int:
        """Set WAL and full sync, create the tables, check the schema; the newest seq."""
        try:
            if not self.read_only:
                mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if mode != "wal":
                    raise JournalError(f"{self.path}: SQLite refused WAL mode (got {mode!r})")
                self._db.execute("PRAGMA synchronous=FULL")
                self._db.executescript(_SCHEMA)
                if self.meta("schema") is None:
                    self.set_meta("schema", str(SCHEMA_VERSION))
            schema = self.meta("schema")
            if schema != str(SCHEMA_VERSION):
                raise JournalError(
                    f"{self.path}: journal schema {schema}, this program reads {SCHEMA_VERSION}"
                )
            row = self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM journal").fetchone()
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: {error}") from error
        return int(row[0])

    def meta(self, key: str) -> str | None:
        """A metadata value (e.g. the learner spec), None when unset."""
        row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def set_meta(self, key: str, value: str) -> None:
        """Set a metadata value (durable on return)."""
        self._write("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, value))

    def append_step(
        self,
        state: int,
        action: int,
        reward: float,
        next_state: int,
        terminated: bool,
        rng: str,
    ) -> Record:
        """Durably record one transition and return its row.

        Values are converted to Python ``int``/``float``/``bool`` (numpy scalars are welcome).
        """
        return self._append(
            Kind.STEP, int(state), int(action), float(reward), int(next_state),
            bool(terminated), rng,
        )

    def append_episode_end(self, rng: str) -> Record:
        """Durably record the end of an episode and return its row."""
        return self._append(Kind.EPISODE_END, None, None, None, None, None, rng)

    def records(self, after: int = 0) -> Iterator[Record]:
        """Rows with ``seq > after`` in order."""
        cursor = self._db.execute(
            "SELECT seq, kind, state, action, reward, next_state, terminated, rng, wall_time "
            "FROM journal WHERE seq > ? ORDER BY seq",
            (after,),
        )
        for seq, kind, state, action, reward, next_state, terminated, rng, wall in cursor:
            yield Record(
                seq, Kind(kind), state, action, reward, next_state,
                None if terminated is None else bool(terminated), rng, wall,
            )

    def counts(self, after: int = 0) -> tuple[int, int]:
        """(steps, episode ends) among the rows with ``seq > after``."""
        row = self._db.execute(
            "SELECT COALESCE(SUM(kind = 0), 0), COALESCE(SUM(kind = 1), 0) "
            "FROM journal WHERE seq > ?",
            (after,),
        ).fetchone()
        return int(row[0]), int(row[1])

    def close(self) -> None:
        """Close the database (every row already written is durable)."""
        self._db.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _append(
        self,
        kind: Kind,
        state: int | None,
        action: int | None,
        reward: float | None,
        next_state: int | None,
        terminated: bool | None,
        rng: str,
    ) -> Record:
        record = Record(self.last_seq + 1, kind, state, action, reward, next_state,
                        terminated, rng, time.time())
        self._write(
            "INSERT INTO journal (seq, kind, state, action, reward, next_state, terminated, "
            "rng, wall_time) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (record.seq, int(kind), state, action, reward, next_state,
             None if terminated is None else int(terminated), rng, record.wall_time),
        )
        self.last_seq = record.seq
        return record

    def _write(self, sql: str, parameters: tuple[object, ...]) -> None:
        if self.read_only:
            raise JournalError(f"{self.path}: opened read-only")
        try:
            self._db.execute(sql, parameters)  # autocommit: one fsynced transaction
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: write failed: {error}") from error
