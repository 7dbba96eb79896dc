"""Damaged journals and snapshots of every kind, and what a restart restores from each.

For each kind of damage (:data:`DAMAGES`) a learner directory is filled with synthetic
experience (:func:`bench.journal.learn_synthetic`, the task's SSPQL learner), closed as a
kill would leave it (no snapshot of the last rows, so some rows follow the newest snapshot),
damaged, and reopened by a :class:`~controller.durable.DurableLearner`. Counted: whether the
damage was detected (a journal repair, or a warning about a snapshot), whether the damaged
journal was set aside, the snapshot the restore started from, the rows kept, the rows the
repair reports lost, the steps truly lost (steps learned before the damage less steps
restored: the ground truth, since the bench knows what it learned), and whether learning
goes on (more steps recorded, then a clean reopen with no repair and every step there).
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.journal import learn_synthetic, task_spec
from controller.durable import DurableLearner
from controller.durable.journal import Journal
from controller.durable.snapshot import SnapshotStore
from controller.durable.store import JOURNAL_NAME

Damage = Callable[[Path, np.random.Generator], None]
"""Damages the learner directory given, with the generator given for any randomness."""

PAGE = 4096
"""The journal's SQLite page size (the default)."""


def _journal(directory: Path) -> Path:
    return directory / JOURNAL_NAME


def _overwrite(path: Path, offset: int, data: bytes) -> None:
    with path.open("r+b") as file:
        file.seek(offset)
        file.write(data)


def truncate_journal(directory: Path, rng: np.random.Generator) -> None:
    """The journal file cut at a random point between 40 % and 80 % of its length."""
    path = _journal(directory)
    size = path.stat().st_size
    with path.open("r+b") as file:
        file.truncate(int(size * rng.uniform(0.4, 0.8)))


def random_bytes_over_pages(directory: Path, rng: np.random.Generator) -> None:
    """256 random bytes at a random place in each of 3 random pages (not the first)."""
    path = _journal(directory)
    pages = path.stat().st_size // PAGE
    for page in rng.choice(np.arange(1, pages), size=min(3, pages - 1), replace=False):
        offset = int(page) * PAGE + int(rng.integers(0, PAGE - 256))
        _overwrite(path, offset, rng.bytes(256))


def random_bytes_over_header(directory: Path, rng: np.random.Generator) -> None:
    """The first 100 bytes (SQLite's file header: magic, page size, ...) random."""
    _overwrite(_journal(directory), 0, rng.bytes(100))


def one_row_flipped(directory: Path, rng: np.random.Generator) -> None:
    """One byte inside the RNG text of one row after the newest snapshot flipped: the file
    stays a valid database, only the row's checksum can tell."""
    path = _journal(directory)
    newest = SnapshotStore(directory).load_latest()
    after = newest.seq if newest is not None else 0
    with Journal(path, read_only=True) as journal:
        rows = list(journal.records(after=after))
    row = rows[int(rng.integers(len(rows)))]
    data = path.read_bytes()
    at = data.index(row.rng.encode()) + 5  # each row's RNG state is its own: these bytes
    _overwrite(path, at, bytes([data[at] ^ 0x20]))


def zero_length_journal(directory: Path, rng: np.random.Generator) -> None:
    """The journal emptied to zero bytes (as a failed copy leaves it)."""
    _journal(directory).write_bytes(b"")


def missing_journal(directory: Path, rng: np.random.Generator) -> None:
    """The journal deleted; the snapshots are left."""
    _journal(directory).unlink()


def older_journal(directory: Path, rng: np.random.Generator) -> None:
    """The journal replaced by an older copy of itself: the newest snapshot covers rows it
    lacks (a backup restored over it)."""
    newest = SnapshotStore(directory).paths()[0]
    seq = int(newest.name.split("-")[1].split(".")[0])
    db = sqlite3.connect(_journal(directory), isolation_level=None)
    try:
        db.execute("DELETE FROM journal WHERE seq > ?", (seq // 2,))
        db.execute("VACUUM")  # no trace of the newer rows left in the file
    finally:
        db.close()


def newest_snapshot_flipped(directory: Path, rng: np.random.Generator) -> None:
    """One bit flipped in the middle of the newest snapshot (its checksum no longer
    matches)."""
    path = SnapshotStore(directory).paths()[0]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def both_snapshots_bad(directory: Path, rng: np.random.Generator) -> None:
    """Both snapshots damaged: the newest truncated, the older random bytes."""
    newest, older = SnapshotStore(directory).paths()[:2]
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    older.write_bytes(rng.bytes(older.stat().st_size))


def snapshots_and_journal_bad(directory: Path, rng: np.random.Generator) -> None:
    """Both snapshots bad and random bytes over journal pages: a double fault."""
    both_snapshots_bad(directory, rng)
    random_bytes_over_pages(directory, rng)


DAMAGES: dict[str, Damage] = {
    "journal truncated": truncate_journal,
    "journal pages: random bytes": random_bytes_over_pages,
    "journal header: random bytes": random_bytes_over_header,
    "journal row: one bit": one_row_flipped,
    "journal zero-length": zero_length_journal,
    "journal missing": missing_journal,
    "journal older copy": older_journal,
    "newest snapshot: bit flip": newest_snapshot_flipped,
    "both snapshots bad": both_snapshots_bad,
    "both snapshots + journal pages": snapshots_and_journal_bad,
}
"""Every kind of damage the section applies, by name."""


class _Warnings(logging.Handler):
    """Collects the warnings of durable learning while a learner opens."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def run_case(
    directory: Path, damage: Damage, rng: np.random.Generator, steps: int
) -> dict[str, Any]:
    """Learn ``steps``, damage, reopen, learn on; the counts of :mod:`this module <.>`."""
    spec = task_spec()
    learner = DurableLearner(directory, spec, snapshot_every=5)
    learn_synthetic(learner, steps, rng)
    before = learner.progress
    learner.close()  # as a kill leaves it: the last rows follow the newest snapshot
    newest = SnapshotStore(directory).load_latest()
    damage(directory, rng)
    warnings = _Warnings()
    logger = logging.getLogger("controller.durable")
    logger.addHandler(warnings)
    try:
        reopened = DurableLearner(directory, spec, snapshot_every=5)
    finally:
        logger.removeHandler(warnings)
    try:
        report, restored = reopened.report, reopened.progress
        learn_synthetic(reopened, 50, rng)
        after = reopened.progress.steps
    finally:
        reopened.close()
    with DurableLearner(directory, spec) as again:
        goes_on = again.report.repair is None and again.progress.steps == after
    repair = report.repair
    return {
        "steps_before": before.steps,
        "rows_before": before.seq,
        "newest_snapshot_row": newest.seq if newest else None,
        "detected": bool(warnings.messages),
        "set_aside": bool(repair and repair.set_aside),
        "restored_from_row": report.snapshot_seq if report.snapshot else 0,
        "rows_kept": repair.kept if repair else before.seq,
        "rows_lost_reported": repair.lost if repair else 0,
        "steps_restored": restored.steps,
        "steps_lost": before.steps - restored.steps,
        "learning_goes_on": goes_on,
        "warnings": warnings.messages,
    }


def run(scratch: Path, quick: bool, rng: np.random.Generator) -> dict[str, Any]:
    """Every damage of :data:`DAMAGES` on a fresh directory (300 steps each quick, else
    3000)."""
    steps = 300 if quick else 3000
    cases = {name: run_case(scratch / f"damage-{i}", damage, rng, steps)
             for i, (name, damage) in enumerate(DAMAGES.items())}
    return {"steps_learned": steps, "cases": cases}


def table(results: dict[str, Any]) -> str:
    """The damage section as a readable table."""
    header = (f"{'damage':<32} {'detected':>8} {'set aside':>9} {'from row':>8} {'kept':>6} "
              f"{'lost(rep)':>9} {'steps':>6} {'lost':>5} {'goes on':>7}")
    rows = [f"damaged state ({results['steps_learned']} synthetic steps learned before each; "
            "lost(rep): rows the repair reports lost; steps/lost: restored / truly lost)",
            header]
    for name, c in results["cases"].items():
        rows.append(f"{name:<32} {_yes(c['detected']):>8} {_yes(c['set_aside']):>9} "
                    f"{c['restored_from_row']:>8} {c['rows_kept']:>6} "
                    f"{c['rows_lost_reported']:>9} {c['steps_restored']:>6} "
                    f"{c['steps_lost']:>5} {_yes(c['learning_goes_on']):>7}")
    return "\n".join(rows)


def _yes(flag: bool) -> str:
    return "yes" if flag else "NO"
