"""Fleet sharing between real Zenoh sessions on loopback: what is learned, never twice."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import msgspec
import numpy as np
import pytest
from support.fleet import (
    FLEET,
    agent,
    client,
    exchange,
    learn,
    member,
    pump_until,
    router,
    steps,
    visits,
)

from controller.config import ControllerConfig
from controller.durable import StateError
from controller.durable.cli import forget_fleet, reset
from controller.fleet import keys
from controller.fleet.member import FleetMember
from controller.fleet.messages import (
    VERSION,
    CountRow,
    OriginCounts,
    SharedStep,
    Snapshot,
    Spaces,
    TransitionBatch,
    batch_problem,
    decode_batch,
    encode,
    snapshot_problem,
)
from controller.learners import agent_specs
from controller.learning import make_agent
from runtime.processes import free_port

SPACES = Spaces((432, 24), 4)


def _batch(**changes: object) -> TransitionBatch:
    good = TransitionBatch(VERSION, FLEET.name, "ra", 1, [SharedStep(0, 5, 1, -0.5, 6, False)])
    return msgspec.structs.replace(good, **changes)


@pytest.mark.parametrize(("changes", "sender", "expected"), [
    ({}, "ra", None),
    ({"version": 2}, "ra", "version 2"),
    ({"fleet": "other"}, "ra", "fleet 'other'"),
    ({"member": "intruder"}, "intruder", "not a member"),
    ({}, "rb", "speaking under 'rb'"),
    ({"first_seq": 0}, "ra", "sequence number 0"),
    ({"steps": []}, "ra", "0 steps"),
    ({"steps": [SharedStep(0, 432, 1, 0.0, 6, False)]}, "ra", "outside 0..431"),
    ({"steps": [SharedStep(1, 5, 1, 0.0, 24, False)]}, "ra", "outside 0..23 of turn"),
    ({"steps": [SharedStep(0, 5, 4, 0.0, 6, False)]}, "ra", "action 4"),
    ({"steps": [SharedStep(2, 5, 1, 0.0, 6, False)]}, "ra", "sub-task 2"),
    ({"steps": [SharedStep(0, 5, 1, math.nan, 6, False)]}, "ra", "not finite"),
    ({"steps": [SharedStep(0, 5, 1, math.inf, 6, False)]}, "ra", "not finite"),
])
def test_a_batch_is_refused_for_each_unsound_part(changes: dict[str, object], sender: str,
                                                 expected: str | None) -> None:
    problem = batch_problem(_batch(**changes), FLEET, SPACES, sender)
    if expected is None:
        assert problem is None
    else:
        assert problem is not None and expected in problem


def test_a_batch_survives_the_wire_and_garbage_does_not() -> None:
    batch = _batch(first_seq=7)
    assert decode_batch(encode(batch)) == batch
    assert len(encode(batch)) < 40  # array-like msgpack: no field names on the wire
    for garbage in (b"", b"\x93\x01\x02", msgspec.msgpack.encode({"version": 1})):
        with pytest.raises(ValueError, match="not a fleet message"):
            decode_batch(garbage)


def test_a_snapshot_must_add_up() -> None:
    rows = [CountRow(0, 5, 1, 6, 3, 1.5, 1)]
    good = Snapshot(VERSION, FLEET.name, "rb", [OriginCounts("ra", 3, rows)])
    assert snapshot_problem(good, FLEET, SPACES, "rb") is None
    short = Snapshot(VERSION, FLEET.name, "rb", [OriginCounts("ra", 4, rows)])
    assert "add up to 3" in str(snapshot_problem(short, FLEET, SPACES, "rb"))
    bad = Snapshot(VERSION, FLEET.name, "rb", [OriginCounts("ra", 3, [CountRow(0, 5, 1, 6, 3,
                                                                                1.5, 4)])])
    assert "terminations" in str(snapshot_problem(bad, FLEET, SPACES, "rb"))
    stranger = Snapshot(VERSION, FLEET.name, "rb", [OriginCounts("zz", 3, rows)])
    assert "not a member" in str(snapshot_problem(stranger, FLEET, SPACES, "rb"))


def _replayed(transitions: list[tuple[int, int, float, int, bool]]) -> np.ndarray:
    """Q of a fresh approach learner that observed ``transitions`` in order."""
    spec = agent_specs(ControllerConfig())["approach"]
    fresh = make_agent(spec.name, spec.n_states, spec.n_actions, seed=spec.seed,
                       goal_states=spec.goal_states, **spec.params)
    for step in transitions:
        fresh.observe(*step)
    return np.array(fresh.q)


def test_members_learn_each_others_transitions_once() -> None:
    port = free_port()
    mine, theirs = steps(0, 40), steps(1, 25)
    with router(port), member("ra", port) as a, member("rb", port) as b:
        learn(a, mine)
        learn(b, theirs)
        pump_until([a, b], lambda: a.stats.absorbed.get("rb") == 25
                   and b.stats.absorbed.get("ra") == 40, "both members' transitions")
        np.testing.assert_array_equal(visits(a), visits(b))
        assert visits(a).sum() == 65  # own echo never counted: 40 own + 25 shared
        np.testing.assert_array_equal(agent(b).q, _replayed(theirs + mine))
        # The same batch again (a repeat on the wire) is a duplicate; a new one after it is
        # learned, and arrives after it (one key, one session: in order).
        with client(port) as replayer:
            again = TransitionBatch(VERSION, FLEET.name, "ra", 1,
                                    [SharedStep(0, *s) for s in mine[:16]])
            replayer.put(keys.transitions("ra"), encode(again))
            before = b.stats.duplicates
            learn(a, steps(2, 3))
            pump_until([a, b], lambda: b.stats.absorbed["ra"] == 43, "the next batch")
            assert b.stats.duplicates == before + 16
        np.testing.assert_array_equal(visits(a), visits(b))
        assert a.stats.duplicates >= 43  # a's own echo, dropped
        assert a.stats.dropped == {} and b.stats.dropped == {}


def test_a_late_joiner_catches_up_from_snapshots_and_a_leaver_changes_nothing() -> None:
    port = free_port()
    with router(port), member("rb", port) as b:
        with member("ra", port) as a:
            exchange(a, b, 30, 10)
        held = visits(b)  # a has left: b keeps everything
        assert held.sum() == 40
        with member("rc", port) as c:  # joins after a left: b's snapshot holds a's part
            assert c.stats.from_snapshots == {"ra": 30, "rb": 10}
            np.testing.assert_array_equal(visits(c), held)
            learn(b, steps(3, 5))
            pump_until([b, c], lambda: c.stats.absorbed.get("rb") == 5, "live after joining")
            np.testing.assert_array_equal(visits(c), visits(b))
        assert b.stats.dropped == {}


def test_a_gap_is_filled_from_a_snapshot() -> None:
    port = free_port()
    with router(port), member("ra", port) as a, member("rb", port) as b:
        learn(a, steps(0, 16))
        pump_until([b], lambda: b._queued == 1 or b.stats.absorbed.get("ra") == 16,
                   "the first batch queued")
        b._inbox.get_nowait()  # lost on the way (as if the inbox had overflowed)
        b._queued -= 1
        learn(a, steps(1, 16))
        pump_until([a, b], lambda: b.ledger.high.get("ra") == 32, "the gap filled")
        assert b.stats.snapshot_requests == 2  # joining, then the gap
        assert b.stats.from_snapshots == {"ra": 32}  # the held batch: then a duplicate
        np.testing.assert_array_equal(visits(a), visits(b))


def test_bad_messages_are_counted_and_dropped_and_change_nothing() -> None:
    port = free_port()
    with router(port), member("ra", port) as a, member("rb", port) as b:
        with client(port) as sender:
            sender.put(keys.transitions("ra"), b"\x00garbage")
            sender.put(keys.transitions("ra"), encode(_batch(steps=[
                SharedStep(0, 999, 1, 0.0, 6, False)])))
            sender.put(keys.transitions("ra"), encode(_batch(steps=[
                SharedStep(0, 5, 1, math.nan, 6, False)])))
            sender.put(keys.transitions("ra"), encode(_batch(member="rb")))
            sender.put(keys.transitions("zz"), encode(_batch(member="zz")))
            learn(a, steps(0, 4))  # a marker: arrives after the senders' (another session:
            pump_until([a, b], lambda: b.stats.absorbed.get("ra") == 4  # so wait for all)
                       and sum(b.stats.dropped.values()) == 5, "the marker and the drops")
        assert b.stats.dropped == {"malformed": 1, "out of range": 1, "not finite": 1,
                                   "impostor": 1, "unknown member": 1}
        np.testing.assert_array_equal(visits(a), visits(b))
        assert visits(b).sum() == 4


def test_restart_resumes_from_the_journal_without_counting_twice(tmp_path: Path) -> None:
    port = free_port()
    state = tmp_path / "rb"
    with router(port), member("ra", port) as a:
        with member("rb", port, state) as b:
            exchange(a, b, 20, 6)
        learn(a, steps(2, 10))  # while b is down
        with member("rb", port, state) as b:  # restored: 26 from its journal, 10 from a
            assert b.stats.from_snapshots == {"ra": 10}
            assert b.ledger.high == {"ra": 30, "rb": 6}
            np.testing.assert_array_equal(visits(a), visits(b))
            learn(b, steps(3, 2))  # its numbering goes on: 7, 8 (a learns them, not twice)
            pump_until([a, b], lambda: a.stats.absorbed.get("rb") == 8, "b's new transitions")
            assert visits(a).sum() == visits(b).sum() == 38
            sharing = b.learners.approach  # what the recorders read through the wrapper
            assert sharing.q is agent(b).q and sharing.model is agent(b).model
            assert sharing.progress is not None and sharing.plan is agent(b).plan


def test_a_crash_between_the_ledger_and_the_journal_loses_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    port = free_port()
    state = tmp_path / "rb"

    def crashing(self: FleetMember, shared: Sequence[SharedStep]) -> list[int | None]:
        if shared:
            raise KeyboardInterrupt  # the process dies: the ledger has counted, no learner has
        return []

    with router(port), member("ra", port) as a:
        learn(a, steps(0, 12))
        original = FleetMember._apply
        monkeypatch.setattr(FleetMember, "_apply", crashing)
        with pytest.raises(KeyboardInterrupt), member("rb", port, state):
            pass  # joining learns a's 12 from its snapshot: the crash comes first
        monkeypatch.setattr(FleetMember, "_apply", original)
        with member("rb", port, state) as b:  # the ledger held 12, the journals none
            assert b.ledger.high == {"ra": 12}
            assert b.stats.from_snapshots == {}  # nothing learned twice from the snapshot
            np.testing.assert_array_equal(visits(a), visits(b))
            assert b.learners.approach.progress.steps == 12
        with member("rb", port, state) as b:  # and once more: nothing pending any more
            np.testing.assert_array_equal(visits(a), visits(b))


def test_after_a_state_reset_the_fleet_teaches_it_all_again(tmp_path: Path) -> None:
    port = free_port()
    state = tmp_path / "rb"
    with router(port), member("ra", port) as a:
        with member("rb", port, state) as b:
            exchange(a, b, 10, 3)
        for sub in ("approach", "turn"):
            reset(state / sub)  # the learners forget; a ledger kept would now lie
        with pytest.raises(StateError, match="reset without the ledger"), member(
                "rb", port, state):
            pass
        assert (state / "fleet.sqlite") in forget_fleet(state)  # as sspql state reset does
        assert not (state / "fleet.sqlite").exists()
        with member("rb", port, state) as b:  # its own 3 come back too: numbering goes on
            assert b.stats.from_snapshots == {"ra": 10, "rb": 3}
            np.testing.assert_array_equal(visits(a), visits(b))
            learn(b, steps(2, 2))
            pump_until([a, b], lambda: a.stats.absorbed.get("rb") == 5, "b's next two")
            assert a.stats.duplicates == 10  # a's own echo only: b's new ones were learned
