"""A damaged journal's way back: find the damage, keep every row that verifies, set it aside.

:func:`diagnose` says what is wrong with a learner directory's journal given the newest intact
snapshot: missing or empty while a snapshot exists, unreadable, failing SQLite's check or a
row's checksum, rows missing from the numbering, or ending before the snapshot. Then
:func:`rebuild` writes a new journal holding every row that still verifies, with their own
numbers (read through SQLite while it can, else straight from the pages,
:mod:`controller.durable.pages`), and records the numbers that are gone in the ``lost``
metadata. The writer (:func:`repair`) then renames the damaged file (and its ``-wal`` and
``-shm``) to ``journal.damaged-<time>.sqlite`` for inspection and moves the new one into
place; ``sspql state show`` rebuilds into a temporary directory and touches nothing.

Restoring the newest intact snapshot plus the rows after it that verify is then the ordinary
restore. What the damage cost is counted in :class:`Repair`: rows after the snapshot that are
gone are learning lost (steps or episode ends); rows up to the snapshot that are gone are only
history (the snapshot holds what they taught).

A repair interrupted by a crash is safe: the new journal is complete (``journal.sqlite.repair``)
before the damaged one is moved; :func:`finish_interrupted` completes or discards it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import os
import sqlite3
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from controller.durable.journal import COLUMNS, Journal, JournalError, RawRow, SchemaError, verifies
from controller.durable.pages import header_pages, highest_divider, scan

JOURNAL_NAME = "journal.sqlite"
"""The journal's file name inside a learner directory."""

REPAIR_NAME = JOURNAL_NAME + ".repair"
"""A new journal being built by :func:`repair` (complete once the damaged one is moved)."""

_SIDE_FILES = ("", "-wal", "-shm")


@dataclass(frozen=True, slots=True)
class Repair:
    """What a damaged journal cost. ``lost`` are rows after the snapshot the restore starts
    from (learning lost: steps or episode ends); ``history`` rows up to it (kept in the
    snapshot, gone from the journal); ``kept`` rows verified and kept; ``end_unknown``: the
    journal's end is gone, so more rows than ``lost`` may have followed (a truncated, empty
    or missing journal)."""

    reason: str
    kept: int
    lost: int
    history: int
    snapshot_seq: int
    end_unknown: bool
    set_aside: Path | None
    """Where the damaged journal was moved (None: it was missing, or a read-only look)."""

    def describe(self) -> str:
        """One line for the log and ``sspql state show``."""
        aside = f", set aside as {self.set_aside.name}" if self.set_aside else ""
        start = (f"snapshot row {self.snapshot_seq}" if self.snapshot_seq
                 else "the journal alone (no intact snapshot)")
        more = ", perhaps more (the journal's end is gone)" if self.end_unknown else ""
        history = (f"; {self.history} older rows gone from the history only (the snapshot "
                   f"holds their learning)" if self.history else "")
        return (f"damaged journal ({self.reason}){aside}; restored from {start} plus the rows "
                f"after it that verify: {self.kept} rows kept, {self.lost} "
                f"row{'s' * (self.lost != 1)} (steps or episode ends) lost{more}{history}")


def diagnose(path: Path, snapshot_seq: int, *, every_row: bool = False) -> str | None:
    """What is wrong with the journal at ``path`` when the newest intact snapshot covers row
    ``snapshot_seq`` (0: no snapshot), or None when it is whole or new. Reads only. The
    checksums checked are those of the rows after the snapshot (what a restore reads; the
    file's structure is checked whole), or of ``every_row`` (``sspql state show``)."""
    if not path.exists():
        return "missing" if snapshot_seq else None
    if path.stat().st_size == 0:
        return "empty file" if snapshot_seq else None
    # The log first: a controller writing meanwhile only adds rows SQLite then reads too.
    logged = max((row[0] for row in _page_rows(path, wal_only=True)), default=0)
    try:
        with Journal(path, read_only=True) as journal:
            problem = journal.check(after=0 if every_row else snapshot_seq)
            if problem is None and journal.last_seq < snapshot_seq:
                problem = (f"ends at row {journal.last_seq}, but a snapshot covers row "
                           f"{snapshot_seq}")
            if problem is None and logged > journal.last_seq:  # SQLite stops at a bad frame
                problem = (f"damaged write-ahead log: it holds rows up to {logged}, SQLite "
                           f"reads up to {journal.last_seq}")
    except SchemaError:
        return None  # not damage: the writer upgrades or refuses it
    except JournalError as error:
        problem = str(error).removeprefix(f"{path}: ")
    pages = header_pages(path)
    if problem is not None and pages is not None and pages[0] < pages[1]:
        # Named only once SQLite fails: a checkpoint cut short by a kill also leaves a file
        # shorter than its header says, and SQLite then simply replays the log.
        problem = f"truncated: {pages[0]} of the {pages[1]} pages its header records ({problem})"
    return problem


def _meta(path: Path) -> tuple[str | None, list[tuple[int, int]], int | None]:
    """(learner spec, lost ranges, newest number) of a damaged journal as far as SQLite reads
    them; when it cannot, the spec from the pages, no ranges and None (the end unknown)."""
    try:
        with Journal(path, read_only=True) as journal:
            return journal.meta("spec"), list(journal.lost), journal.last_seq
    except (JournalError, OSError):
        pass
    for _, values in scan(path):  # a meta row: (key, value); the spec is written once
        if len(values) == 2 and values[0] == "spec" and isinstance(values[1], str):
            with contextlib.suppress(ValueError):
                if isinstance(json.loads(values[1]), dict):
                    return values[1], [], None
    return None, [], None


def _verified_rows(path: Path) -> Iterator[RawRow]:
    """Every row of the journal at ``path`` that verifies: through SQLite as far as it reads,
    then from every page (a damaged b-tree hides leaves SQLite cannot reach; a row found both
    ways is the caller's to drop)."""
    with contextlib.suppress(JournalError, sqlite3.DatabaseError, OSError), \
            Journal(path, read_only=True) as journal:
        yield from (row for row in journal.rows() if verifies(row))
    yield from _page_rows(path)


def _page_rows(path: Path, *, wal_only: bool = False) -> Iterator[RawRow]:
    """The journal rows that verify among the cells of :func:`~.pages.scan`."""
    for rowid, values in scan(path, wal_only=wal_only):
        if len(values) == len(COLUMNS) and values[0] is None:
            row = _as_row(rowid, values)
            if row is not None and verifies(row):
                yield row


def _as_row(rowid: int, values: list[object]) -> RawRow | None:
    """A page cell as a journal row (the REAL columns as floats: SQLite stores integral reals
    as integers), or None when its types are not a journal row's."""
    _, kind, state, action, reward, next_state, terminated, rng, wall, crc = values
    ints = (kind, state, action, next_state, terminated, crc)
    if not all(v is None or isinstance(v, int) for v in ints) or not isinstance(kind, int):
        return None
    if not isinstance(rng, str) or not isinstance(wall, (int, float)):
        return None
    if reward is not None and not isinstance(reward, (int, float)):
        return None
    return (rowid, kind, state, action,  # type: ignore[return-value]
            None if reward is None else float(reward), next_state, terminated, rng,
            float(wall), crc)


def _gaps(journal: Journal, top: int) -> list[tuple[int, int]]:
    """Inclusive ranges of numbers in ``1..top`` that have no row."""
    gaps, expected = [], 1
    for row in journal.rows():
        if row[0] > expected:
            gaps.append((expected, row[0] - 1))
        expected = row[0] + 1
    if expected <= top:
        gaps.append((expected, top))
    return gaps


def _count(ranges: list[tuple[int, int]], *, above: int = 0, upto: int | None = None) -> int:
    """How many numbers of ``ranges`` are > ``above`` and <= ``upto``."""
    total = 0
    for first, last in ranges:
        first, last = max(first, above + 1), last if upto is None else min(last, upto)
        total += max(0, last - first + 1)
    return total


def rebuild(source: Path, target: Path, snapshot_seq: int, spec: str | None,
            reason: str) -> Repair:
    """Write a new journal at ``target`` from every row of ``source`` that verifies, its
    metadata (the learner spec: ``source``'s if readable, else ``spec``) and its lost
    numbers. ``set_aside`` of the result is None (see :func:`repair`)."""
    stored_spec, old_lost, old_top = _meta(source) if source.exists() else (None, [], None)
    with Journal(target) as journal:
        spec_text = stored_spec or spec
        if spec_text is not None:
            journal.set_meta("spec", spec_text)
        kept = journal.insert_rows(_verified_rows(source)) if source.exists() else 0
        if old_top is None:  # the end is gone: the b-tree's keys still bound it from below
            divider = highest_divider(source) if source.exists() else 0
            top = max(journal.last_seq, snapshot_seq, divider + 1 if divider else 0)
        else:
            top = max(journal.last_seq, snapshot_seq, old_top)
        lost = _gaps(journal, top)
        journal.set_lost(lost)
    already = {n for first, last in old_lost for n in range(first, last + 1)}
    new = [(n, n) for first, last in lost for n in range(first, last + 1) if n not in already]
    return Repair(reason, kept, _count(new, above=snapshot_seq),
                  _count(new, upto=snapshot_seq), snapshot_seq,
                  old_top is None or old_top < snapshot_seq, None)


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(path: Path) -> None:
    for suffix in _SIDE_FILES:
        with contextlib.suppress(FileNotFoundError):
            path.with_name(path.name + suffix).unlink()


def finish_interrupted(directory: Path) -> None:
    """Complete a :func:`repair` a crash interrupted: its new journal goes into place when
    the damaged one was already moved, else it is discarded (the repair runs again)."""
    pending, journal = directory / REPAIR_NAME, directory / JOURNAL_NAME
    if not pending.exists():
        return
    if journal.exists():
        _remove(pending)
    else:
        pending.rename(journal)
        _fsync_dir(directory)


def repair(directory: Path, snapshot_seq: int, spec: str, reason: str) -> Repair:
    """Rebuild the damaged journal of ``directory`` (see :func:`rebuild`), move the damaged
    files aside as ``journal.damaged-<time>.sqlite[-wal|-shm]`` and put the new one in place.
    The caller holds the directory's writer lock."""
    journal, pending = directory / JOURNAL_NAME, directory / REPAIR_NAME
    _remove(pending)
    result = rebuild(journal, pending, snapshot_seq, spec, reason)
    aside = None
    if journal.exists():
        stamp = datetime.datetime.now().strftime("%Y%m%dT%H%M%S")
        aside = directory / f"journal.damaged-{stamp}.sqlite"
        for n in range(1, 1000):
            if not aside.exists():
                break
            aside = directory / f"journal.damaged-{stamp}-{n}.sqlite"
        for suffix in _SIDE_FILES:
            side = journal.with_name(journal.name + suffix)
            if side.exists():
                side.rename(aside.with_name(aside.name + suffix))
    pending.rename(journal)
    _fsync_dir(directory)
    return dataclasses.replace(result, set_aside=aside)


@contextlib.contextmanager
def rebuilt_copy(directory: Path, snapshot_seq: int, spec: str | None,
                 reason: str) -> Iterator[tuple[Path, Repair]]:
    """A rebuilt journal of ``directory`` in a temporary directory (deleted on exit), for a
    read-only look at what a repair would restore: (its path, the repair's counts)."""
    with tempfile.TemporaryDirectory(prefix="sspql-repair-") as scratch:
        target = Path(scratch) / JOURNAL_NAME
        yield target, rebuild(directory / JOURNAL_NAME, target, snapshot_seq, spec, reason)
