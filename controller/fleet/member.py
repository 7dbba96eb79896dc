"""One controller's membership of a fleet: share what it learns, learn what the others share.

:func:`join_fleet` wraps the controller's two learners (:class:`Sharing`), so every transition
the task journals is also queued to be shared, and returns the :class:`FleetMember` the
controller loop calls :meth:`FleetMember.pump` on. Zenoh's callbacks only queue what arrives;
every learner call happens in :meth:`~FleetMember.pump`, on the loop's thread (the learners are
not thread-safe), with a bounded amount of work per call so the control loop keeps its pace.

- **Sending**: own transitions are numbered 1, 2, 3, ... over the member's life (the ledger
  keeps the count across restarts) and published in batches of at most ``batch`` steps, at
  least every ``flush_s``, with congestion control "block" (Zenoh never drops them).
- **Receiving**: each batch is checked (:func:`~controller.fleet.messages.batch_problem`); a
  bad one is counted by reason and dropped. Of a sound one, the steps numbered at most what is
  held of its origin are duplicates (dropped: nothing counted twice, one's own echo included);
  the next ones are learned through the learner's own update (``record_step``: journaled like
  one's own); a batch after a gap waits while a snapshot is asked for.
- **Joining**: before the loop starts, every member's snapshot is asked for (its counts of
  every origin it holds, :class:`~controller.fleet.messages.Snapshot`); per origin the one
  holding most is taken and its difference to what this member holds is learned, count by
  count. A member that leaves takes nothing with it: what it shared is in every ledger.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import msgspec
import zenoh

from controller.durable import DurableLearner, StateError
from controller.fleet import keys
from controller.fleet.config import SHARED_SUBTASKS, FleetConfig
from controller.fleet.ledger import (
    LEDGER_NAME,
    Ledger,
    Planned,
    difference,
    replay,
    step_rows,
)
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
    decode_snapshot,
    encode,
    snapshot_problem,
)
from controller.learners import TaskLearners
from runtime.runs import write_atomically

log = logging.getLogger(__name__)

INBOX_LIMIT = 10_000
"""Batches queued at most; past it a batch is dropped (a gap, caught up by a snapshot)."""

WAITING_LIMIT = 256
"""Batches after a gap held per origin at most, while the snapshot that fills it is awaited."""

RECOVER_EVERY_S = 1.0
"""Shortest pause between two snapshot requests made to fill gaps."""

_BATCH, _SNAPSHOT = range(2)

Accepted = tuple[str, int, list[CountRow], list[SharedStep]]
"""Steps of one origin accepted to be learned: origin, held after them, their counts, them."""


class Learner(Protocol):
    """What the member needs of a learner (an agent or a :class:`DurableLearner`)."""

    def act(self, s: int) -> int: ...

    def observe(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None: ...

    def end_episode(self) -> None: ...


class FleetStats(msgspec.Struct):
    """What one member sent, learned and dropped (bytes: msgpack payloads)."""

    member: str
    sent_batches: int = 0
    sent_transitions: int = 0
    sent_bytes: int = 0
    received_batches: int = 0
    received_bytes: int = 0
    absorbed: dict[str, int] = {}
    """Transitions learned from each origin's batches."""
    from_snapshots: dict[str, int] = {}
    """Transitions learned from snapshots of counts, per origin."""
    duplicates: int = 0
    """Received transitions already held (one's own echo, a repeat): dropped."""
    dropped: dict[str, int] = {}
    """Messages dropped, by reason."""
    waiting: int = 0
    """Batches still held after a gap when the member stopped."""
    snapshot_requests: int = 0
    absorb_cpu_s: float = 0.0
    """Processor time spent learning others' transitions (s)."""


class Sharing:
    """A learner whose every observed transition is also handed to the fleet member; any
    other attribute (Q table, plan, model, progress) is the learner's own."""

    def __init__(self, agent: Learner, member: FleetMember, subtask: int) -> None:
        self.agent = agent
        self._member = member
        self._subtask = subtask

    def act(self, s: int) -> int:
        return self.agent.act(s)

    def observe(self, s: int, a: int, r: float, s_next: int, terminated: bool) -> None:
        self.agent.observe(s, a, r, s_next, terminated)
        self._member.own(SharedStep(self._subtask, int(s), int(a), float(r), int(s_next),
                                    bool(terminated)))

    def end_episode(self) -> None:
        self.agent.end_episode()

    def __getattr__(self, name: str) -> Any:
        """The learner's attribute, else its bare agent's (a DurableLearner's Q, plan and
        model, which the recorders read through this wrapper as through the learner)."""
        try:
            return getattr(self.agent, name)
        except AttributeError:
            inner = getattr(self.agent, "agent", None)
            if inner is None:
                raise
            return getattr(inner, name)


class FleetMember:
    """The fleet side of one controller (see the module docstring)."""

    def __init__(self, fleet: FleetConfig, robot: str, session: zenoh.Session,
                 learners: TaskLearners, ledger: Ledger) -> None:
        """Learn what the ledger counted that a crash kept from the learners; nothing is
        received until :meth:`join`. ``learners``: the controller's; :attr:`learners` are the
        same, sharing."""
        fleet.check_member(robot)
        self.fleet = fleet
        self.robot = robot
        self.session = session
        self.ledger = ledger
        self._learners: dict[int, Learner] = {SHARED_SUBTASKS.index("approach"): learners.approach,
                                              SHARED_SUBTASKS.index("turn"): learners.turn}
        self.learners = dataclasses.replace(
            learners, approach=Sharing(learners.approach, self, self._index("approach")),
            turn=Sharing(learners.turn, self, self._index("turn")))
        """The controller's learners, each sharing what it journals."""
        shared = {SHARED_SUBTASKS.index(name) for name in fleet.subtasks}
        n_actions = {_agent(learner).n_actions for learner in self._learners.values()}
        self.spaces = Spaces(
            tuple(_agent(self._learners[i]).n_states if i in shared else 0
                  for i in range(len(SHARED_SUBTASKS))), max(n_actions))
        self.stats = FleetStats(member=robot)
        self._inbox: queue.SimpleQueue[tuple[int, str, Any]] = queue.SimpleQueue()
        self._backlog: deque[tuple[int, str, Any]] = deque()
        self._queued = 0
        self._own: list[SharedStep] = []
        self._own_since = 0.0
        self._waiting: dict[str, dict[int, TransitionBatch]] = {}
        self._accepted: list[Accepted] = []
        self._pending_high: dict[str, int] = {}
        self._absorb_due = 0.0
        self._recover_due = 0.0
        self._declared: list[Any] = []
        self._ledger_lock = threading.Lock()
        """Held while the ledger changes and while a snapshot is read from it (Zenoh's
        thread answers snapshot queries at once, whatever the control loop is doing)."""
        self._publisher = session.declare_publisher(
            keys.transitions(robot), congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        self._recover_pending_rows()

    @staticmethod
    def _index(subtask: str) -> int:
        return SHARED_SUBTASKS.index(subtask)

    # -- start --
    def _recover_pending_rows(self) -> None:
        """Learn what the ledger counted but a crash kept from the learners' journals."""
        journaled = {i: _journal_seq(learner) for i, learner in self._learners.items()}
        pending = self.ledger.pending(journaled)
        self._check_learners_hold_the_ledger(pending)
        seqs = self._apply([planned.step for planned in pending])
        for planned, seq in zip(pending, seqs, strict=True):
            if seq is not None and seq != planned.jseq:
                raise StateError(f"{self.ledger.path}: planned journal row {planned.jseq} of "
                                 f"{SHARED_SUBTASKS[planned.subtask]} became row {seq}")
        if pending:
            log.warning("fleet: learned %d shared transitions a crash had left unjournaled",
                        len(pending))

    def _check_learners_hold_the_ledger(self, pending: Sequence[Planned]) -> None:
        """StateError when the ledger counts more transitions of a sub-task than its learner
        has journaled or is about to (``pending``): the learners were reset and the ledger
        kept, which would claim knowledge the learner lacks (the fleet's transitions would
        never be learned again)."""
        for subtask, learner in self._learners.items():
            if not isinstance(learner, DurableLearner):
                continue
            counted = sum(count.n for counts in self.ledger.counts.values()
                          for key, count in counts.items() if key[0] == subtask)
            due = sum(1 for planned in pending if planned.subtask == subtask)
            if counted > learner.progress.steps + due or (due and learner.progress.seq
                                                          < min(p.jseq for p in pending
                                                                if p.subtask == subtask) - 1):
                raise StateError(
                    f"{self.ledger.path} counts {counted} transitions of "
                    f"{SHARED_SUBTASKS[subtask]} but its learner holds {learner.progress.steps}: "
                    f"the learners were reset without the ledger; delete {self.ledger.path} "
                    "(the next start learns the fleet's knowledge again)")

    def join(self, timeout_s: float) -> None:
        """Subscribe, serve this member's snapshot, and catch up from the others' (waits for
        their answers up to ``timeout_s``)."""
        self._declared.append(self.session.declare_subscriber(
            keys.TRANSITIONS_ALL, lambda sample: self._push(_BATCH, sample)))
        replies = self.session.get(keys.SNAPSHOT_ALL, timeout=timeout_s,
                                   consolidation=zenoh.ConsolidationMode.NONE)
        self.stats.snapshot_requests += 1
        snapshots = [self._snapshot_of(reply) for reply in replies]
        self._learn_snapshots([s for s in snapshots if s is not None], joining=True)
        self._declared.append(self.session.declare_queryable(
            keys.snapshot(self.robot), self._answer))
        held = {origin: high for origin, high in self.ledger.high.items() if high}
        log.info("fleet %s: %s joined holding %s", self.fleet.name, self.robot,
                 held or "nothing yet")

    def _push(self, kind: int, sample: zenoh.Sample) -> None:
        """Zenoh's thread: queue a sample (dropped past :data:`INBOX_LIMIT`)."""
        if self._queued >= INBOX_LIMIT:
            self._count_drop("inbox full")
            return
        self._queued += 1
        self._inbox.put((kind, str(sample.key_expr), sample.payload.to_bytes()))

    # -- the loop's part --
    def own(self, step: SharedStep) -> None:
        """A transition this robot journaled: queue it to be shared."""
        if not self.spaces.n_states[step.subtask]:
            return
        if not self._own:
            self._own_since = time.monotonic()
        self._own.append(step)
        if len(self._own) >= self.fleet.batch:
            self.flush()

    def pump(self, now: float) -> None:
        """Send what is due; every ``absorb_every_s``, learn up to about ``absorb_max`` of
        the transitions that arrived, in one ledger and one journal transaction per learner
        (so absorbing touches few control ticks, each by a few milliseconds)."""
        if self._own and now - self._own_since >= self.fleet.flush_s:
            self.flush()
        if now < self._absorb_due:
            return
        self._absorb_due = now + self.fleet.absorb_every_s
        budget = self.fleet.absorb_max
        while budget > 0 and (item := self._next_item()) is not None:
            kind, key, payload = item
            if kind == _BATCH:
                budget -= self._receive(key, payload)
            else:
                self._commit()
                self._learn_snapshots([payload], joining=False)
                budget = 0
        self._commit()

    def _high(self, origin: str) -> int:
        """Transitions of ``origin`` held, counting those accepted in this pump."""
        return self._pending_high.get(origin, self.ledger.high.get(origin, 0))

    def _commit(self) -> None:
        """Learn what this pump accepted."""
        if self._accepted:
            self._learn(self._accepted)
            self._accepted = []
            self._pending_high.clear()

    def _next_item(self) -> tuple[int, str, Any] | None:
        if self._backlog:
            return self._backlog.popleft()
        try:
            item = self._inbox.get_nowait()
        except queue.Empty:
            return None
        if item[0] == _BATCH:
            self._queued -= 1
        return item

    def flush(self) -> None:
        """Count this robot's queued transitions in the ledger and publish them."""
        size = self.fleet.batch
        while self._own:
            steps, self._own = self._own[:size], self._own[size:]
            first = self.ledger.high.get(self.robot, 0) + 1
            with self._ledger_lock:
                self.ledger.add([(self.robot, first + len(steps) - 1, step_rows(steps))])
            payload = encode(TransitionBatch(VERSION, self.fleet.name, self.robot, first, steps))
            self._publisher.put(payload)
            self.stats.sent_batches += 1
            self.stats.sent_transitions += len(steps)
            self.stats.sent_bytes += len(payload)

    def _receive(self, key: str, payload: bytes) -> int:
        """Check and learn one batch; returns the steps learned."""
        self.stats.received_batches += 1
        self.stats.received_bytes += len(payload)
        try:
            sender = keys.robot_of(key)
            batch = decode_batch(payload)
        except ValueError as error:
            return self._count_drop("malformed", key, error)
        problem = batch_problem(batch, self.fleet, self.spaces, sender)
        if problem:
            return self._count_drop(_reason(problem), key, problem)
        if batch.member == self.robot:
            self.stats.duplicates += len(batch.steps)
            return 0
        return self._take(batch)

    def _take(self, batch: TransitionBatch) -> int:
        """Learn the steps of ``batch`` not yet held; hold it if a gap comes before it."""
        origin = batch.member
        high = self._high(origin)
        last = batch.first_seq + len(batch.steps) - 1
        if last <= high:
            self.stats.duplicates += len(batch.steps)
            return 0
        if batch.first_seq > high + 1:
            self._hold(batch)
            return 0
        new = batch.steps[high + 1 - batch.first_seq:]
        self.stats.duplicates += len(batch.steps) - len(new)
        self._accepted.append((origin, last, step_rows(new), new))
        self._pending_high[origin] = last
        self.stats.absorbed[origin] = self.stats.absorbed.get(origin, 0) + len(new)
        return len(new) + self._release(origin)

    def _hold(self, batch: TransitionBatch) -> None:
        """Keep a batch that follows a gap, and ask the fleet for the snapshot that fills it."""
        waiting = self._waiting.setdefault(batch.member, {})
        if len(waiting) < WAITING_LIMIT:
            waiting[batch.first_seq] = batch
        now = time.monotonic()
        if now >= self._recover_due:
            self._recover_due = now + RECOVER_EVERY_S
            self.stats.snapshot_requests += 1
            self.session.get(keys.SNAPSHOT_ALL, self._on_reply,
                             timeout=self.fleet.snapshot_timeout_s,
                             consolidation=zenoh.ConsolidationMode.NONE)

    def _on_reply(self, reply: zenoh.Reply) -> None:
        """Zenoh's thread: queue a snapshot reply."""
        snapshot = self._snapshot_of(reply)
        if snapshot is not None:
            self._inbox.put((_SNAPSHOT, "", snapshot))

    def _release(self, origin: str) -> int:
        """Learn the held batches of ``origin`` that now follow on; the steps learned."""
        waiting = self._waiting.get(origin, {})
        learned = 0
        while waiting:
            high = self._high(origin)
            ready = [seq for seq in waiting if seq <= high + 1]
            if not ready:
                break
            for seq in ready:
                batch = waiting.pop(seq)
                if seq + len(batch.steps) - 1 > high:
                    learned += self._take(batch)
        return learned

    def _snapshot_of(self, reply: zenoh.Reply) -> Snapshot | None:
        """A reply's snapshot if it is sound (else counted and dropped); one's own is None."""
        if reply.ok is None:
            return None
        key = str(reply.ok.key_expr)
        try:
            sender = keys.robot_of(key)
            snapshot = decode_snapshot(reply.ok.payload.to_bytes())
        except ValueError as error:
            self._count_drop("malformed snapshot", key, error)
            return None
        if sender == self.robot:
            return None
        problem = snapshot_problem(snapshot, self.fleet, self.spaces, sender)
        if problem:
            self._count_drop("snapshot: " + _reason(problem), key, problem)
            return None
        return snapshot

    def _learn_snapshots(self, snapshots: Iterable[Snapshot], *, joining: bool) -> None:
        """Per origin, learn the difference to the snapshot holding most of it. One's own
        transitions are taken only when joining (this member lost its state: the fleet kept
        them); later its own numbering has moved on."""
        best: dict[str, OriginCounts] = {}
        for snapshot in snapshots:
            for held in snapshot.origins:
                if held.origin not in best or held.high > best[held.origin].high:
                    best[held.origin] = held
        for name, counts in sorted(best.items()):
            if (name == self.robot and not joining) or counts.high <= self.ledger.high.get(
                    name, 0):
                continue
            extra = difference(counts.rows, self.ledger.counts.get(name, {}))
            if extra is None:
                self._count_drop("snapshot disagrees with the ledger", name,
                                 "its counts lack transitions already held")
                continue
            steps = list(replay(extra))
            self._learn([(name, counts.high, extra, steps)])
            self.stats.from_snapshots[name] = self.stats.from_snapshots.get(name, 0) + len(steps)
            self._release(name)
            self._commit()

    def _learn(self, accepted: Sequence[Accepted]) -> None:
        """Count each origin's rows in the ledger (with the journal rows its steps become),
        then learn the steps through each learner's own update."""
        started = time.process_time()
        journal = {i: _journal_seq(learner) for i, learner in self._learners.items()}
        steps = [step for *_, part in accepted for step in part]
        planned = []
        for step in steps:
            journal[step.subtask] += 1
            planned.append(Planned(step.subtask, journal[step.subtask], step))
        with self._ledger_lock:
            self.ledger.add([(origin, high, rows) for origin, high, rows, _ in accepted],
                            planned if self.ledger.path else ())
        self._apply(steps)
        self.stats.absorb_cpu_s += time.process_time() - started

    def _apply(self, steps: Sequence[SharedStep]) -> list[int | None]:
        """Learn shared steps through each learner's own update, in order per sub-task;
        a durable learner journals each sub-task's in one transaction. Per step, its journal
        row number (None in memory)."""
        seqs: list[int | None] = [None] * len(steps)
        for subtask, learner in self._learners.items():
            mine = [i for i, step in enumerate(steps) if step.subtask == subtask]
            rows = [(steps[i].s, steps[i].a, steps[i].r, steps[i].s_next, steps[i].terminated)
                    for i in mine]
            if isinstance(learner, DurableLearner):
                for i, seq in zip(mine, learner.record_steps(rows), strict=True):
                    seqs[i] = seq
            else:
                for row in rows:
                    learner.observe(*row)
        return seqs

    def _answer(self, query: zenoh.Query) -> None:
        """Zenoh's thread: reply with this member's snapshot (what its ledger holds now; its
        own transitions not yet sent follow live, and the asker is subscribed already)."""
        with self._ledger_lock:
            origins = [OriginCounts(origin, high, list(self.ledger.rows(origin)))
                       for origin, high in sorted(self.ledger.high.items())]
        snapshot = Snapshot(VERSION, self.fleet.name, self.robot, origins)
        with query:
            query.reply(keys.snapshot(self.robot), encode(snapshot))

    def _count_drop(self, reason: str, key: str = "", detail: object = "") -> int:
        self.stats.dropped[reason] = self.stats.dropped.get(reason, 0) + 1
        if self.stats.dropped[reason] <= 3:
            log.warning("fleet: dropped a message on %s: %s", key or "?", detail or reason)
        return 0

    def close(self) -> None:
        """Send what is queued, stop listening, write the stats file."""
        with contextlib.suppress(zenoh.ZError):
            self.flush()
        for declared in self._declared:
            with contextlib.suppress(zenoh.ZError):
                declared.undeclare()
        with contextlib.suppress(zenoh.ZError):
            self._publisher.undeclare()
        self.stats.waiting = sum(len(w) for w in self._waiting.values())
        if self.fleet.stats_file:
            write_atomically(self.fleet.stats_file, msgspec.json.encode(self.stats) + b"\n")


def _reason(problem: str) -> str:
    """A short class of a problem, to count drops by (the detail goes to the log)."""
    for marker, reason in (("not a member", "unknown member"), ("speaking under", "impostor"),
                           ("version", "version"), ("fleet", "other fleet"),
                           ("not finite", "not finite"), ("outside", "out of range"),
                           ("sub-task", "out of range"), ("steps,", "size"),
                           ("sequence", "sequence"), ("add up", "inconsistent counts"),
                           ("count", "inconsistent counts"), ("twice", "inconsistent counts")):
        if marker in problem:
            return reason
    return "invalid"


def _agent(learner: Learner) -> Any:
    """The bare agent inside a learner (a DurableLearner's, or itself)."""
    return getattr(learner, "agent", learner)


def _journal_seq(learner: Learner) -> int:
    """A durable learner's newest journal row (0 in memory)."""
    return learner.progress.seq if isinstance(learner, DurableLearner) else 0


class NoFleet:
    """Not in a fleet: the learners as they are, nothing to pump."""

    def __init__(self, learners: TaskLearners) -> None:
        self.learners = learners

    def pump(self, now: float) -> None:
        """Nothing to do."""


@contextlib.contextmanager
def join_fleet(fleet: FleetConfig | None, robot: str, session: zenoh.Session,
               learners: TaskLearners, state_dir: str | None) -> Iterator[FleetMember | NoFleet]:
    """The controller's membership of ``fleet`` for one run (``NoFleet`` when None): its
    ``learners`` share what they journal; its ledger lives in ``state_dir`` (None: in
    memory); it has caught up with the fleet when the block starts. Leaving sends what is
    queued and writes the stats file."""
    if fleet is None:
        yield NoFleet(learners)
        return
    ledger = Ledger(Path(state_dir) / LEDGER_NAME if state_dir else None)
    try:
        member = FleetMember(fleet, robot, session, learners, ledger)
        try:
            member.join(fleet.snapshot_timeout_s)
            yield member
        finally:
            member.close()
            log.info("fleet %s: %s sent %d transitions, learned %s (+ %s from snapshots), "
                     "%d duplicates, dropped %s", fleet.name, robot,
                     member.stats.sent_transitions, member.stats.absorbed or "none",
                     member.stats.from_snapshots or "none", member.stats.duplicates,
                     member.stats.dropped or "none")
    finally:
        ledger.close()


__all__ = ["FleetMember", "FleetStats", "NoFleet", "Sharing", "join_fleet"]
