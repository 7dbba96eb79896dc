"""The experience journal: one SQLite row per transition and per episode end, durable on return.

SQLite in WAL mode with ``synchronous=FULL`` fsyncs the write-ahead log on every commit, so
when :meth:`Journal.append_step` returns, the row survives a kill or a power cut. Each row
carries a sequence number (1, 2, 3, ... without gaps; the primary key, so a row can never be
written twice), the learner's RNG state *after* the row was applied (a learner restored from a
snapshot and this journal draws the same random numbers as one that never stopped) and a
CRC-32 of all its fields (:func:`checksum`), so bytes damaged on the disk are caught when the
row is read, not learned from. :meth:`Journal.check` checks a journal (SQLite's own
``quick_check``, the numbering, the checksums of the rows a restore reads, or of all); a
damaged one is rebuilt from the rows
that still verify by :mod:`controller.durable.repair`, and the numbers it lost are kept in the
``lost`` metadata (:attr:`Journal.lost`), so the numbering stays exact.

Read-only opening (:class:`Journal` with ``read_only``) never creates a file: a journal without
a ``-wal`` is opened ``immutable`` (nothing is pending), one with ``-wal`` and ``-shm`` through
SQLite's read-only mode with a read-only ``-shm`` (the controller may be writing; nothing is
written, not even the shared-memory index), and one whose ``-shm`` is missing is copied to a
temporary directory first.

The journal keeps the whole history (a robot makes a few transitions per second, so a year
is a few hundred MB at most): if every snapshot is lost the learner is rebuilt from row 1.
One writer at a time (the controller); readers (``sspql state show``) may open it read-only
while the controller runs.
"""

from __future__ import annotations

import enum
import json
import shutil
import sqlite3
import tempfile
import time
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

SCHEMA_VERSION = 2
"""Bumped when the table layout changes; a newer journal is refused, not misread. Version 1
(rows without a checksum) is upgraded in place when a writer opens it."""

COLUMNS = ("seq", "kind", "state", "action", "reward", "next_state", "terminated", "rng",
           "wall_time", "crc")
"""The journal table's columns in order (``crc`` is :func:`checksum` of the others)."""

RawRow = tuple[int, int, int | None, int | None, float | None, int | None, int | None, str,
               float, int | None]
"""One journal row as stored: the values of :data:`COLUMNS`."""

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
    wall_time REAL NOT NULL,
    crc INTEGER
);
"""

_SELECT = f"SELECT {', '.join(COLUMNS)} FROM journal"
_INSERT = f"INSERT INTO journal ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})"


def checksum(*values: object) -> int:
    """CRC-32 of a row's fields (all of :data:`COLUMNS` but ``crc``, in order), over a text
    form that survives SQLite's storage (REAL columns come back as the same double)."""
    text = "|".join("~" if v is None else repr(float(v)) if isinstance(v, float) else str(v)
                    for v in values)
    return zlib.crc32(text.encode())


def _stored(record: Record) -> RawRow:
    """A record as its journal row, checksum included."""
    terminated = None if record.terminated is None else int(record.terminated)
    values = (record.seq, int(record.kind), record.state, record.action, record.reward,
              record.next_state, terminated, record.rng, record.wall_time)
    return (*values, checksum(*values))


def verifies(row: RawRow) -> bool:
    """True if a stored row's checksum matches its fields."""
    return row[-1] == checksum(*row[:-1])


class JournalError(RuntimeError):
    """The journal cannot be opened or written; the controller must stop, not act on."""


class SchemaError(JournalError):
    """A journal of another schema version: not damage, so never repaired, only refused."""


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
        self._copy: tempfile.TemporaryDirectory[str] | None = None
        if read_only and not self.path.exists():
            raise JournalError(f"{self.path}: no journal here")
        try:
            self._db = (
                self._connect_read_only()
                if read_only
                else sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            )
        except (sqlite3.DatabaseError, OSError) as error:
            self._drop_copy()
            raise JournalError(f"{self.path}: {error}") from error
        try:
            self.last_seq: int = self._prepare()
            """Sequence number of the newest row or lost number (0 when empty)."""
        except BaseException:
            self.close()
            raise

    def _connect_read_only(self) -> sqlite3.Connection:
        """A read-only connection that creates no file next to the journal (see the module
        docstring for the three cases)."""
        wal, shm = (self.path.with_name(self.path.name + suffix) for suffix in ("-wal", "-shm"))
        path, query = self.path.resolve(), "immutable=1"
        if wal.exists() and wal.stat().st_size > 0:
            if shm.exists():
                query = "mode=ro&readonly_shm=1"  # the -shm is read, never written
            else:
                self._copy = tempfile.TemporaryDirectory(prefix="sspql-journal-")
                path = Path(self._copy.name) / self.path.name
                shutil.copyfile(self.path, path)
                shutil.copyfile(wal, path.with_name(path.name + "-wal"))
                query = "mode=ro"
        return sqlite3.connect(f"{path.as_uri()}?{query}", uri=True, isolation_level=None,
                               check_same_thread=False)

    def _prepare(self) -> int:
        """Set WAL and full sync, create the tables, check (or upgrade) the schema; the newest
        seq."""
        try:
            if not self.read_only:
                mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if mode != "wal":
                    raise JournalError(f"{self.path}: SQLite refused WAL mode (got {mode!r})")
                self._db.execute("PRAGMA synchronous=FULL")
                self._db.executescript(_SCHEMA)
                if self.meta("schema") is None:
                    self.set_meta("schema", str(SCHEMA_VERSION))
                elif self.meta("schema") == "1":
                    self._upgrade_from_1()
            schema = self.meta("schema")
            if schema == "1":
                raise SchemaError(f"{self.path}: journal schema 1 (rows without checksums): "
                                   "start the controller on it once to upgrade it")
            if schema != str(SCHEMA_VERSION):
                raise SchemaError(
                    f"{self.path}: journal schema {schema}, this program reads {SCHEMA_VERSION}"
                )
            self.lost: list[tuple[int, int]] = [
                (int(a), int(b)) for a, b in json.loads(self.meta("lost") or "[]")
            ]
            """Inclusive ranges of sequence numbers whose rows were lost to damage (each one
            counted in a repair's warning); no other number is missing."""
            row = self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM journal").fetchone()
        except (sqlite3.DatabaseError, ValueError, TypeError) as error:
            raise JournalError(f"{self.path}: {error}") from error
        return max([int(row[0]), *(b for _, b in self.lost)])

    def _upgrade_from_1(self) -> None:
        """Schema 1 had no checksums: add the column and sum the rows as they stand, in one
        transaction."""
        self._db.create_function("row_checksum", len(COLUMNS) - 1, checksum, deterministic=True)
        self._db.execute("BEGIN IMMEDIATE")
        try:
            if "crc" not in {r[1] for r in self._db.execute("PRAGMA table_info(journal)")}:
                self._db.execute("ALTER TABLE journal ADD COLUMN crc INTEGER")
            self._db.execute(f"UPDATE journal SET crc = row_checksum({', '.join(COLUMNS[:-1])})")
            self._db.execute("UPDATE meta SET value = ? WHERE key = 'schema'",
                             (str(SCHEMA_VERSION),))
            self._db.execute("COMMIT")
        except BaseException:
            self._db.execute("ROLLBACK")
            raise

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

    def append_steps(
        self, steps: Sequence[tuple[int, int, float, int, bool]], rng: str
    ) -> list[Record]:
        """Durably record several transitions ``(state, action, reward, next_state,
        terminated)`` in one transaction (one fsync: all or none survive a crash), each with
        the RNG state ``rng`` (learning never draws from it), and return their rows."""
        if self.read_only:
            raise JournalError(f"{self.path}: opened read-only")
        now = time.time()
        records = [Record(self.last_seq + offset, Kind.STEP, int(state), int(action),
                          float(reward), int(next_state), bool(terminated), rng, now)
                   for offset, (state, action, reward, next_state, terminated)
                   in enumerate(steps, 1)]
        rows = [_stored(record) for record in records]
        try:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.executemany(_INSERT, rows)
            self._db.execute("COMMIT")
        except sqlite3.DatabaseError as error:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
            raise JournalError(f"{self.path}: write failed: {error}") from error
        if records:
            self.last_seq = records[-1].seq
        return records

    def append_episode_end(self, rng: str) -> Record:
        """Durably record the end of an episode and return its row."""
        return self._append(Kind.EPISODE_END, None, None, None, None, None, rng)

    def records(self, after: int = 0) -> Iterator[Record]:
        """Rows with ``seq > after`` in order; :class:`JournalError` at a row that fails its
        checksum or cannot be read (run :meth:`check` first to know beforehand)."""
        try:
            for row in self.rows(after):
                if not verifies(row):
                    raise JournalError(f"{self.path}: row {row[0]} fails its checksum")
                seq, kind, state, action, reward, next_state, terminated, rng, wall, _ = row
                yield Record(
                    seq, Kind(kind), state, action, reward, next_state,
                    None if terminated is None else bool(terminated), rng, wall,
                )
        except (sqlite3.DatabaseError, ValueError) as error:
            raise JournalError(f"{self.path}: {error}") from error

    def rows(self, after: int = 0) -> Iterator[RawRow]:
        """Stored rows with ``seq > after`` in order, unchecked (sqlite3.DatabaseError where
        the file is damaged)."""
        yield from self._db.execute(f"{_SELECT} WHERE seq > ? ORDER BY seq", (after,))

    def check(self, after: int = 0) -> str | None:
        """What is wrong with this journal, or None when it is whole: SQLite's
        ``quick_check`` (the file's structure), the numbering (rows plus :attr:`lost` cover
        ``1..last_seq`` exactly) and the checksum of every row numbered above ``after`` (all
        by default; a restore from a snapshot reads only the rows after it)."""
        try:
            problems = [r[0] for r in self._db.execute("PRAGMA quick_check(3)")]
            if problems != ["ok"]:
                text = "; ".join(" ".join(p.split()) for p in problems)
                return f"SQLite integrity check: {text[:200]}"
            count, low = self._db.execute(
                "SELECT COUNT(*), COALESCE(MIN(seq), 1) FROM journal").fetchone()
            in_lost = sum(
                self._db.execute("SELECT COUNT(*) FROM journal WHERE seq BETWEEN ? AND ?",
                                 (first, last)).fetchone()[0]
                for first, last in self.lost
            )
            lost = sum(last - first + 1 for first, last in self.lost)
            if in_lost or low < 1 or count + lost != self.last_seq:
                return (f"{self.last_seq - lost - count + in_lost} of rows 1..{self.last_seq} "
                        "are missing from the numbering")
            bad = sum(not verifies(row) for row in self.rows(after))
        except sqlite3.DatabaseError as error:
            return f"unreadable: {error}"
        if bad:
            return "1 row fails its checksum" if bad == 1 else f"{bad} rows fail their checksum"
        return None

    def counts(self, after: int = 0) -> tuple[int, int]:
        """(steps, episode ends) among the rows with ``seq > after``."""
        row = self._db.execute(
            "SELECT COALESCE(SUM(kind = 0), 0), COALESCE(SUM(kind = 1), 0) "
            "FROM journal WHERE seq > ?",
            (after,),
        ).fetchone()
        return int(row[0]), int(row[1])

    def insert_rows(self, rows: Iterable[RawRow]) -> int:
        """Copy stored rows in (a repair), keeping their numbers and checksums; a number
        already present is skipped. One transaction; returns how many were added."""
        if self.read_only:
            raise JournalError(f"{self.path}: opened read-only")
        try:
            before = self._db.total_changes
            self._db.execute("BEGIN IMMEDIATE")
            self._db.executemany(_INSERT.replace("INSERT", "INSERT OR IGNORE"), rows)
            self._db.execute("COMMIT")
            added = self._db.total_changes - before
            row = self._db.execute("SELECT COALESCE(MAX(seq), 0) FROM journal").fetchone()
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: write failed: {error}") from error
        self.last_seq = max(self.last_seq, int(row[0]))
        return added

    def set_lost(self, lost: list[tuple[int, int]]) -> None:
        """Record the ranges of numbers lost to damage (see :attr:`lost`)."""
        self.set_meta("lost", json.dumps(lost))
        self.lost = list(lost)
        self.last_seq = max([self.last_seq, *(b for _, b in lost)])

    def close(self) -> None:
        """Close the database (every row already written is durable)."""
        self._db.close()
        self._drop_copy()

    def _drop_copy(self) -> None:
        if self._copy is not None:
            self._copy.cleanup()
            self._copy = None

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
        self._write(_INSERT, _stored(record))
        self.last_seq = record.seq
        return record

    def _write(self, sql: str, parameters: tuple[object, ...]) -> None:
        if self.read_only:
            raise JournalError(f"{self.path}: opened read-only")
        try:
            self._db.execute(sql, parameters)  # autocommit: one fsynced transaction
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: write failed: {error}") from error
