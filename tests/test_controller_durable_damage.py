"""A damaged journal has a way back, and ``sspql state show`` only reads (issue 13).

A row damaged on the disk costs exactly that row; an old one is reported by ``state show``;
a repair cut short is finished or redone; a schema-1 journal is upgraded in place; ``state
show`` creates no file in a (read-only) state directory, reports what is missing or damaged,
and leaves quietly when its reader does. (Every kind of damage, each detected on open with
learning going on: ``bench faults --quick``, in tests/test_bench_faults.py.)
"""

from __future__ import annotations

import shutil
import sqlite3
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.durable_child import SPEC, Durable, MemoryLearner, learn
from support.processes import ROOT

from controller.durable import DurableLearner, open_read_only
from controller.durable.journal import Journal, JournalError
from controller.durable.repair import REPAIR_NAME
from controller.durable.snapshot import SnapshotStore
from controller.durable.store import JOURNAL_NAME


def _learn_without_final_snapshot(directory: Path, steps: int) -> int:
    """Learn ``steps`` and close as a kill would (rows after the newest snapshot); the
    newest row."""
    learner = DurableLearner(directory, SPEC, snapshot_every=3)
    try:
        learn(Durable(learner), steps)
        return learner.progress.seq
    finally:
        learner.close()


def test_a_row_damaged_on_disk_costs_that_row_alone(tmp_path: Path) -> None:
    directory = tmp_path / "approach"
    newest = _learn_without_final_snapshot(directory, 200)
    snapshot = SnapshotStore(directory).load_latest()
    assert snapshot is not None and snapshot.seq < newest - 1
    victim = snapshot.seq + 1
    with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
        row = next(journal.records(after=victim - 1))
    data = (directory / JOURNAL_NAME).read_bytes()
    at = data.index(row.rng.encode()) + 5  # the row's RNG text is unique: its bytes alone
    original = data
    data = data[:at] + bytes([data[at] ^ 0x01]) + data[at + 1 :]
    (directory / JOURNAL_NAME).write_bytes(data)

    # SQLite reads it happily; only the row's checksum tells.
    with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
        assert journal.check() == "1 row fails its checksum"
        with pytest.raises(JournalError, match=f"row {victim} fails its checksum"):
            list(journal.records())
    before = open_read_only(directory)  # a read-only look says what a restore keeps
    assert before.report.repair is not None and before.report.repair.lost == 1
    assert (directory / JOURNAL_NAME).read_bytes() == data  # and it changed nothing

    with DurableLearner(directory, SPEC) as learner:
        repair, progress = learner.report.repair, learner.progress
        assert repair is not None and (repair.kept, repair.lost) == (newest - 1, 1)
        assert not repair.end_unknown and repair.set_aside is not None
        assert repair.set_aside.read_bytes() == data  # kept for inspection as it was
        assert progress.seq == newest
        assert progress.steps == 200 - (row.state is not None)
        assert learner.record_step(0, 0, 0.0, 1, False) == newest + 1  # numbering goes on
    with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
        assert journal.check() is None and journal.lost == [(victim, victim)]
    assert original != data


def test_an_old_row_damaged_on_disk_is_reported_by_state_show(tmp_path: Path) -> None:
    """The controller checks the rows it replays (its start stays short however long the
    history); ``state show`` checks every row and reports one before the snapshot as history
    lost, which costs no learning."""
    directory = tmp_path / "approach"
    _learn_without_final_snapshot(directory, 200)
    with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
        row = next(journal.records(after=10))
    data = bytearray((directory / JOURNAL_NAME).read_bytes())
    data[data.index(row.rng.encode()) + 5] ^= 0x01
    (directory / JOURNAL_NAME).write_bytes(bytes(data))
    shown = open_read_only(directory).report.repair
    assert shown is not None and (shown.lost, shown.history) == (0, 1)
    with DurableLearner(directory, SPEC) as learner:
        assert learner.report.repair is None and learner.progress.steps == 200


def test_a_schema_1_journal_is_upgraded_in_place(tmp_path: Path) -> None:
    directory = tmp_path / "approach"
    with DurableLearner(directory, SPEC, snapshot_every=10**6) as learner:
        learn(Durable(learner), 80)
    for path in SnapshotStore(directory).paths():
        path.unlink()  # the whole learner from the journal alone
    with sqlite3.connect(directory / JOURNAL_NAME) as db:  # as version 1 wrote it
        db.execute("ALTER TABLE journal DROP COLUMN crc")
        db.execute("UPDATE meta SET value = '1' WHERE key = 'schema'")
    with pytest.raises(JournalError, match="schema 1"):
        Journal(directory / JOURNAL_NAME, read_only=True)
    with DurableLearner(directory, SPEC) as learner:
        assert learner.report.repair is None and learner.progress.steps == 80
    with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
        assert journal.check() is None and journal.meta("schema") == "2"
    reference = MemoryLearner()
    learn(reference, 80)
    np.testing.assert_array_equal(open_read_only(directory).agent.q, reference.agent.q)


def test_a_repair_cut_short_by_a_crash_is_finished_or_redone(tmp_path: Path) -> None:
    directory = tmp_path / "approach"
    _learn_without_final_snapshot(directory, 60)
    journal, pending = directory / JOURNAL_NAME, directory / REPAIR_NAME
    pending.write_bytes(b"half a new journal")  # cut short while the new one was written
    with DurableLearner(directory, SPEC) as learner:  # the journal in place is the one
        assert learner.report.repair is None and learner.progress.steps == 60
    assert not pending.exists()
    journal.rename(pending)  # cut short after the damaged one was moved: the new one is done
    with DurableLearner(directory, SPEC) as learner:
        assert learner.report.repair is None and learner.progress.steps == 60
    assert not pending.exists() and journal.exists()


# ------------------------------------------------------------------------ state show


def _files(directory: Path) -> dict[str, tuple[int, int]]:
    """Every file below ``directory`` with its size and modification time (ns)."""
    return {str(p.relative_to(directory)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(directory.rglob("*")) if p.is_file()}


def _state_show(directory: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # noqa: S603 - our own entry point
        [sys.executable, "-m", "sspql.cli", "state", "show", str(directory)],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
    )


def _read_only_copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    for path in [target, *target.rglob("*")]:
        mode = path.stat().st_mode
        path.chmod(mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    return target


@pytest.fixture
def killed_state(tmp_path: Path) -> Path:
    """A state directory as a SIGKILL leaves it: each journal with its ``-wal`` and ``-shm``
    (copied while the learners are open), plus the episode counter."""
    live, state = tmp_path / "live", tmp_path / "state"
    learners = [DurableLearner(live / name, SPEC, snapshot_every=3)
                for name in ("approach", "turn")]
    try:
        for learner, steps in zip(learners, (120, 40), strict=True):
            learn(Durable(learner), steps)
        shutil.copytree(live, state)
    finally:
        for learner in learners:
            learner.close()
    (state / "controller.json").write_text('{"next_episode": 7}')
    assert (state / "approach" / f"{JOURNAL_NAME}-wal").exists()
    assert (state / "approach" / f"{JOURNAL_NAME}-shm").exists()
    return state


def test_state_show_creates_nothing_in_a_read_only_copy(
    killed_state: Path, tmp_path: Path
) -> None:
    clean = tmp_path / "clean"
    shutil.copytree(killed_state, clean)
    with DurableLearner(clean / "approach", SPEC), DurableLearner(clean / "turn", SPEC):
        pass  # a clean close: checkpointed, no -wal left
    no_shm = tmp_path / "no-shm"
    shutil.copytree(killed_state, no_shm)
    (no_shm / "approach" / f"{JOURNAL_NAME}-shm").unlink()  # a partial copy
    for source in (killed_state, clean, no_shm):
        copy = _read_only_copy(source, tmp_path / f"ro-{source.name}")
        before = _files(copy)
        shown = _state_show(copy)
        assert shown.returncode == 0, shown.stderr
        assert "120 steps" in shown.stdout and "40 steps" in shown.stdout
        assert f"{copy / 'controller.json'}: next task episode 7" in shown.stdout
        assert _files(copy) == before, source.name  # no -wal/-shm, nothing touched


def test_state_show_reports_a_missing_or_damaged_part(killed_state: Path) -> None:
    shutil.rmtree(killed_state / "turn")
    with Journal(killed_state / "approach" / JOURNAL_NAME, read_only=True) as journal:
        row = next(journal.records(after=journal.last_seq - 5))
    wal = killed_state / "approach" / f"{JOURNAL_NAME}-wal"  # where a killed writer's rows are
    data = bytearray(wal.read_bytes())
    # One byte of that row's newest copy. (Not of the newest row: a newest frame damaged is
    # a write torn by a power cut, which SQLite rightly drops, not acknowledged, not acted on.)
    data[data.rindex(row.rng.encode()) + 5] ^= 0x01
    wal.write_bytes(bytes(data))
    newest = SnapshotStore(killed_state / "approach").paths()[0]
    newest.write_bytes(newest.read_bytes()[:50])
    (killed_state / "controller.json").write_text("{")
    before = _files(killed_state)

    shown = _state_show(killed_state)
    assert shown.returncode == 1, shown.stderr
    assert "Traceback" not in shown.stderr
    assert f"{killed_state / 'turn'}: MISSING" in shown.stdout
    assert "journal: DAMAGED: damaged journal (" in shown.stdout
    assert f"snapshot {newest.name}: DAMAGED (" in shown.stdout
    assert f"{killed_state / 'controller.json'}: DAMAGED" in shown.stdout
    assert _files(killed_state) == before


def test_state_show_into_a_closed_pipe_leaves_quietly(killed_state: Path) -> None:
    show = subprocess.Popen(  # noqa: S603 - our own entry point
        [sys.executable, "-m", "sspql.cli", "state", "show", str(killed_state)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    assert show.stdout is not None
    show.stdout.close()  # as `| head -1` does, here before anything is printed
    try:
        _, stderr = show.communicate(timeout=60)
    finally:
        if show.poll() is None:
            show.kill()
    assert show.returncode == 141 and stderr == ""
