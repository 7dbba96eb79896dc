"""The journal, the snapshots and the restore of durable learning, and ``sspql state``."""

from __future__ import annotations

import json
import logging
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from support.durable_child import SPEC, Durable, MemoryLearner, learn

from controller.durable import AgentSpec, DurableLearner, StateError, open_read_only
from controller.durable.cli import main as state_main
from controller.durable.journal import Journal, JournalError, Kind
from controller.durable.lock import LOCK_NAME
from controller.durable.snapshot import SnapshotError, SnapshotStore, decode, encode
from controller.durable.store import JOURNAL_NAME


def _learn(directory: Path, steps: int, *, snapshot_every: int = 3) -> None:
    with DurableLearner(directory, SPEC, snapshot_every=snapshot_every) as learner:
        learn(Durable(learner), steps)


def _assert_same_learner(directory: Path, steps: int) -> None:
    """The learner restored from ``directory`` equals one that learned ``steps`` in memory."""
    reference = MemoryLearner()
    learn(reference, steps)
    restored = open_read_only(directory).agent.state_dict()
    expected = reference.agent.state_dict()
    assert restored.meta == expected.meta
    for name, array in expected.arrays.items():
        np.testing.assert_array_equal(restored.arrays[name], array, err_msg=name)


# ------------------------------------------------------------------------------ journal


def test_journal_is_wal_with_full_sync_and_numbers_rows_without_gaps(tmp_path: Path) -> None:
    with Journal(tmp_path / "j.sqlite") as journal:
        first = journal.append_step(np.int64(1), 2, np.float64(0.5), 3, np.bool_(True), "{}")
        second = journal.append_episode_end("{}")
        assert (first.seq, second.seq) == (1, 2)
        assert journal._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert journal._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    with Journal(tmp_path / "j.sqlite", read_only=True) as journal:
        rows = list(journal.records())
        assert [(r.seq, r.kind) for r in rows] == [(1, Kind.STEP), (2, Kind.EPISODE_END)]
        assert (rows[0].state, rows[0].reward, rows[0].terminated) == (1, 0.5, True)
        assert journal.counts() == (1, 1) and journal.counts(after=1) == (0, 1)
        with pytest.raises(JournalError, match="read-only"):
            journal.append_episode_end("{}")


def test_journal_refuses_a_row_twice_and_a_foreign_file(tmp_path: Path) -> None:
    with Journal(tmp_path / "j.sqlite") as journal:
        journal.append_episode_end("{}")
        journal.last_seq = 0  # as if the writer forgot it wrote row 1
        with pytest.raises(JournalError, match="UNIQUE"):
            journal.append_episode_end("{}")
    (tmp_path / "bad.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(JournalError, match="bad.sqlite"):
        Journal(tmp_path / "bad.sqlite")
    with pytest.raises(JournalError, match="no journal"):
        Journal(tmp_path / "missing.sqlite", read_only=True)


def test_journal_of_another_schema_version_is_refused(tmp_path: Path) -> None:
    Journal(tmp_path / "j.sqlite").close()
    with sqlite3.connect(tmp_path / "j.sqlite") as db:
        db.execute("UPDATE meta SET value = '99' WHERE key = 'schema'")
    with pytest.raises(JournalError, match="schema 99"):
        Journal(tmp_path / "j.sqlite")


# ------------------------------------------------------------------------------ snapshots


def test_snapshot_round_trip_and_every_kind_of_damage_is_named() -> None:
    data = encode({"seq": 7, "rng": "x"}, {"a": np.arange(5)})
    meta, arrays = decode(data)
    assert meta == {"seq": 7, "rng": "x"} and arrays["a"].tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(SnapshotError, match="truncated"):
        decode(data[:-10])
    flipped = bytearray(data)
    flipped[-20] ^= 0xFF
    with pytest.raises(SnapshotError, match="checksum"):
        decode(bytes(flipped))
    with pytest.raises(SnapshotError, match="magic"):
        decode(b"PK" + data[2:])


def test_snapshot_store_keeps_the_newest_and_falls_back_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    store = SnapshotStore(tmp_path, keep=2)
    for seq in (5, 10, 15):
        store.write(seq, {"n": seq}, {"x": np.full(3, seq)})
    assert [p.name for p in store.paths()] == ["snapshot-000000000015.snap",
                                               "snapshot-000000000010.snap"]
    newest = store.paths()[0]
    newest.write_bytes(newest.read_bytes()[:100])  # a truncated copy
    with caplog.at_level(logging.WARNING, logger="controller.durable.snapshot"):
        snapshot = store.load_latest()
    assert snapshot is not None and snapshot.seq == 10 and snapshot.meta["n"] == 10
    assert "snapshot-000000000015.snap is damaged (truncated" in caplog.text
    with pytest.raises(ValueError, match="keep must be >= 2"):
        SnapshotStore(tmp_path, keep=1)


# ------------------------------------------------------------------------------ restore


def test_restore_is_snapshot_plus_replay_and_equals_the_uninterrupted_learner(
    tmp_path: Path,
) -> None:
    directory = tmp_path / "approach"
    _learn(directory, 200)
    _learn(directory, 260)  # a second run resumes from the first's snapshot and journal
    with DurableLearner(directory, SPEC) as learner:
        report, progress = learner.report, learner.progress
    assert report.snapshot is not None and report.snapshot_seq <= progress.seq
    assert progress.steps == 260
    _assert_same_learner(directory, 260)


def test_damaged_newest_snapshot_falls_back_to_the_previous_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    directory = tmp_path / "turn"
    _learn(directory, 300)
    newest, previous = SnapshotStore(directory).paths()
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped bit
    newest.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING), DurableLearner(directory, SPEC) as learner:
        report = learner.report
    assert report.snapshot == previous and report.replayed > 0
    assert f"{newest} is damaged (checksum mismatch)" in caplog.text
    _assert_same_learner(directory, 300)


def test_with_every_snapshot_damaged_the_journal_alone_rebuilds_the_learner(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    directory = tmp_path / "approach"
    _learn(directory, 150)
    for path in SnapshotStore(directory).paths():
        path.write_bytes(b"")
    with caplog.at_level(logging.WARNING):
        restored = open_read_only(directory)
    assert restored.report.snapshot is None and restored.report.replayed == restored.progress.seq
    assert caplog.text.count("is damaged") == 2
    _assert_same_learner(directory, 150)


def test_an_open_episode_is_reported_with_its_last_step(tmp_path: Path) -> None:
    directory = tmp_path / "approach"
    with DurableLearner(directory, SPEC) as learner:
        learner.record_step(0, 0, 0.0, 1, False)
        learner.record_step(1, 0, 0.0, 2, False)
        learner.snapshot()  # the open episode's steps all precede the snapshot
    with DurableLearner(directory, SPEC) as learner:
        progress = learner.progress
        assert learner.report.replayed == 0
        assert learner.snapshot() is None  # nothing new since the last snapshot
    assert (progress.steps, progress.episodes, progress.episode_steps) == (2, 0, 2)
    assert progress.last_step is not None and progress.last_step.next_state == 2


def test_another_learner_spec_is_refused_and_an_older_journal_is_set_aside(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    directory = tmp_path / "approach"
    _learn(directory, 60)
    other = AgentSpec("sspql", 5, 4, seed=12, goal_states=[4])
    with pytest.raises(StateError, match="holds the experience of learner"):
        DurableLearner(directory, other)
    snapshot = SnapshotStore(directory).load_latest()
    assert snapshot is not None
    with sqlite3.connect(directory / JOURNAL_NAME) as db:  # an older copy put back
        db.execute("DELETE FROM journal WHERE seq > 3")
    with caplog.at_level(logging.WARNING), DurableLearner(directory, SPEC) as learner:
        repair, progress = learner.report.repair, learner.progress
    assert repair is not None and repair.set_aside is not None and repair.set_aside.exists()
    assert f"ends at row 3, but a snapshot covers row {snapshot.seq}" in caplog.text
    assert (progress.seq, progress.steps) == (snapshot.seq, 60)  # the snapshot holds it all
    assert repair.lost == 0 and repair.end_unknown


def test_a_temporary_file_left_by_a_kill_during_a_snapshot_is_removed(tmp_path: Path) -> None:
    directory = tmp_path / "approach"
    _learn(directory, 30)
    leftover = directory / ".snapshot-000000000040.snap.abc123.tmp"
    leftover.write_bytes(b"half")
    DurableLearner(directory, SPEC).close()
    assert not leftover.exists()


# ------------------------------------------------------------------------------ CLI


def test_state_show_export_and_reset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    state_dir = tmp_path / "state"
    _learn(state_dir / "approach", 120)
    _learn(state_dir / "turn", 40)
    (state_dir / "notes.txt").write_text("operator notes")

    assert state_main(["show", str(state_dir)]) == 0
    shown = capsys.readouterr().out
    assert "approach: learner 'sspql', 5 states x 4 actions" in shown
    assert "120 steps" in shown and "40 steps" in shown and "distinct transitions" in shown

    out = tmp_path / "export"
    assert state_main(["export", str(state_dir), "--out", str(out)]) == 0
    restored = open_read_only(state_dir / "approach").agent
    with np.load(out / "approach.npz") as arrays:
        np.testing.assert_array_equal(arrays["q"], restored.q)
        assert arrays["model_count"].sum() == 120
        np.testing.assert_allclose(arrays["model_probability"],
                                   arrays["model_count"] / np.maximum(
                                       restored.model.visits[arrays["model_state"],
                                                             arrays["model_action"]], 1))
    document = json.loads((out / "turn.json").read_text())
    assert document["progress"]["steps"] == 40 and len(document["q"]) == 5
    assert sum(row["count"] for row in document["model"]) == 40
    assert {"successor", "first_action", "cost", "value"} <= document["plan"].keys()

    assert state_main(["reset", str(state_dir)]) == 1
    assert "pass --yes" in capsys.readouterr().err
    assert state_main(["reset", str(state_dir), "--yes"]) == 0
    assert {p.name for p in state_dir.rglob("*") if p.is_file()} == {"notes.txt", LOCK_NAME}
    assert state_main(["show", str(state_dir)]) == 1
    assert "no learner journal" in capsys.readouterr().err


def test_a_refused_transition_is_not_journaled_and_observe_is_record_step(
    tmp_path: Path,
) -> None:
    with DurableLearner(tmp_path / "turn", SPEC) as learner:
        with pytest.raises(ValueError, match="next state must be in"):
            learner.record_step(0, 1, 0.0, 99, False)
        assert learner.progress.seq == 0
        learner.observe(0, 1, 0.0, 1, False)  # the name BoxPushTask calls
        assert learner.progress.steps == 1
    with Journal(tmp_path / "turn" / JOURNAL_NAME, read_only=True) as journal:
        assert [(r.state, r.next_state) for r in journal.records()] == [(0, 1)]
