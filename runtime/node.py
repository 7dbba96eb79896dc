"""The plumbing every node shares: validated inputs through one inbox, staleness, shutdown.

Zenoh runs subscriber and queryable callbacks on its own threads, so a callback here only
appends the raw sample to a bounded inbox (a :class:`queue.SimpleQueue`, whose hand-over to a
waiting loop costs about half that of a :class:`queue.Queue`) and returns: it never blocks,
decodes or acts. (zenoh-python hands each item from the thread that received it to a Python
thread of the callback's own; calling ours on the receiving thread instead, ``Callback(...,
indirect=False)``, took a tenth off the loop's p99, but replies to queries went missing with it
in a test, and on a loaded machine (load 11-15 on 2 cores) lockstep ran slower with it on
subscriptions alone (8 of 8 alternating runs), so the default stays.) The node's loop (the main
thread) takes events out with :meth:`Node.next_event`, which validates each payload through
:func:`interfaces.codec.decode`. A sample that fails is dropped, counted per key and logged
(rate-limited) with its key; the loop never sees it. Every node holds a liveliness token
``alive/<name>`` while it runs and publishes a :class:`~interfaces.messages.NodeStatus` (with
its drop counts) once a second.

SIGINT and SIGTERM only set a flag (:class:`Shutdown`) that the loop polls, so a signal is
handled between two loop iterations, where the node can still stop its motors and close its
session: the handler itself never touches a lock the loop may hold. It also puts a wake-up
item in the inbox. That is not only for promptness: CPython 3.11's ``SimpleQueue.get`` with a
timeout, interrupted by a signal whose handler runs past the timeout's deadline, then waits
with no timeout at all, until an item comes (a node whose inputs had stopped hung on SIGTERM
until killed, about once in a hundred stops); with an item in the queue it returns at once.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Generic, Protocol, TypeVar

import msgspec
import zenoh

from interfaces.codec import MAX_PAYLOAD_BYTES, MessageError, decode, encode
from interfaces.keys import Keys, check_name
from interfaces.messages import Message, NodeStatus
from interfaces.session import ZenohConfig, open_session
from runtime.notify import Notifier, reporting
from runtime.runs import write_atomically

M = TypeVar("M", bound=Message)

INBOX_SIZE = 4096
"""Samples buffered between Zenoh's threads and the loop; past it samples are dropped (the
bound is checked before each put, so concurrent callbacks may overshoot it by one each)."""

LOG_INTERVAL_S = 5.0
"""At most one log line per key per this many seconds about dropped samples."""

STATUS_PERIOD_S = 1.0
"""How often a node publishes its :class:`~interfaces.messages.NodeStatus`."""

TIMINGS_KEPT = 100_000
"""Durations a :class:`Timings` keeps: enough for percentiles, bounded for a daemon."""

OVERFLOW = "inbox overflow"
"""Reason logged for samples dropped because the loop fell behind."""

POLL_S = 0.05
"""Longest wait of a node's loop for an event, so staleness, stop requests and watchdog kicks
are never late."""


@dataclass(frozen=True, slots=True)
class Received(Generic[M]):
    """A validated sample: the key it arrived on and its message."""

    key: str
    message: M


@dataclass(frozen=True, slots=True)
class Presence:
    """A liveliness token appeared (``alive``) or disappeared; ``node`` is its node name."""

    node: str
    alive: bool


@dataclass(slots=True)
class Request(Generic[M]):
    """A validated query; answer it exactly once with :meth:`reply` or :meth:`fail`."""

    key: str
    message: M
    query: zenoh.Query

    def reply(self, message: Message) -> None:
        """Send ``message`` as the reply and finalise the query (so the getter stops waiting)."""
        with self.query:
            self.query.reply(self.key, encode(message))

    def fail(self, reason: str) -> None:
        """Reply with an error text and finalise the query."""
        with self.query:
            self.query.reply_err(reason.encode())


Event = Received[Message] | Presence | Request[Message]
"""What :meth:`Node.next_event` returns."""


@dataclass(slots=True)
class DropLog:
    """Counts dropped samples per key and logs them, at most once per key per interval."""

    logger: logging.Logger
    interval_s: float = LOG_INTERVAL_S
    counts: dict[str, int] = field(default_factory=dict)
    _last_log: dict[str, float] = field(default_factory=dict)
    _unlogged: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def record(self, key: str, reason: str) -> None:
        """Count one dropped sample on ``key`` and log why (rate-limited). Thread-safe."""
        now = time.monotonic()
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            self._unlogged[key] = self._unlogged.get(key, 0) + 1
            last = self._last_log.get(key)
            if last is not None and now - last < self.interval_s:
                return
            self._last_log[key] = now
            unlogged, self._unlogged[key] = self._unlogged[key], 0
        self.logger.warning(
            "dropped %d sample(s) on %s (total %d): %s", unlogged, key, self.counts[key], reason
        )

    @property
    def total(self) -> int:
        """Samples dropped on every key so far."""
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, int]:
        """A copy of the per-key counts."""
        with self._lock:
            return dict(self.counts)


class Freshness:
    """When each watched key last delivered a valid sample, to tell which inputs are stale."""

    def __init__(self, limits_s: dict[str, float]) -> None:
        for key, limit in limits_s.items():
            if not limit > 0:
                raise ValueError(f"staleness limit for {key!r} must be > 0 s, got {limit}")
        self.limits_s = dict(limits_s)
        self._seen: dict[str, float] = {}

    def seen(self, key: str, now: float) -> None:
        """Record a valid sample on ``key`` at monotonic time ``now`` (s)."""
        if key in self.limits_s:
            self._seen[key] = now

    def stale(self, now: float) -> list[str]:
        """The watched keys with no sample yet or none within their limit, in watch order."""
        return [
            key
            for key, limit in self.limits_s.items()
            if key not in self._seen or now - self._seen[key] > limit
        ]

    def forget(self) -> None:
        """Treat every key as never seen (e.g. after its driver was lost)."""
        self._seen.clear()


class Timings:
    """The latest ``capacity`` durations (s) of something, for percentiles in bounded memory."""

    def __init__(self, capacity: int = TIMINGS_KEPT) -> None:
        self._values: collections.deque[float] = collections.deque(maxlen=capacity)

    def add(self, seconds: float) -> None:
        """Keep one duration (the oldest goes once ``capacity`` are kept)."""
        self._values.append(seconds)

    def values(self) -> list[float]:
        """The kept durations, oldest first."""
        return list(self._values)


class Shutdown:
    """Set by SIGINT/SIGTERM (while installed) or by :meth:`request`; the loop polls it.

    The handler sets a :class:`threading.Event` the main thread never waits on (it waits in
    :meth:`Node.next_event`), so it cannot deadlock against the interrupted main thread, and
    calls each waker (see :meth:`on_request`).
    """

    def __init__(self, event: threading.Event | None = None) -> None:
        self.event = event if event is not None else threading.Event()
        self.signal: int | None = None
        self._wakers: list[Callable[[], None]] = []

    def on_request(self, wake: Callable[[], None]) -> None:
        """Call ``wake`` on every request; it runs in a signal handler, so it must not take a
        lock (``SimpleQueue.put_nowait`` is made for it)."""
        self._wakers.append(wake)

    def request(self, signum: int | None = None) -> None:
        """Ask the loop to stop (``signum`` records which signal did it, if any)."""
        self.signal = signum
        self.event.set()
        for wake in self._wakers:
            wake()

    @property
    def requested(self) -> bool:
        """True once a stop was requested."""
        return self.event.is_set()

    @contextlib.contextmanager
    def handling_signals(self) -> Iterator[Shutdown]:
        """Install SIGINT/SIGTERM handlers for the block (main thread only; else a no-op)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return

        def handler(signum: int, _frame: FrameType | None) -> None:
            self.request(signum)

        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)


@dataclass(frozen=True, slots=True)
class NodeHooks:
    """Optional callbacks for a supervisor (e.g. systemd notify, :func:`supervised`):
    ``ready`` once the node is declared and serving, ``watchdog`` on every loop iteration (at
    least every poll period), ``status`` with the node's state line (about once a second)."""

    ready: Callable[[], None] | None = None
    watchdog: Callable[[], None] | None = None
    status: Callable[[str], None] | None = None

    def notify_ready(self) -> None:
        """Call ``ready`` if given."""
        if self.ready is not None:
            self.ready()

    def kick(self) -> None:
        """Call ``watchdog`` if given."""
        if self.watchdog is not None:
            self.watchdog()


_SAMPLE, _QUERY, _PRESENCE, _REPLY, _WAKE = range(5)


class Node:
    """One node's Zenoh endpoint: typed subscriptions, queryables and liveliness into one inbox.

    Build it with :func:`open_node`. ``next_event`` is for the node's loop thread only.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        name: str,
        *,
        shutdown: Shutdown | None = None,
        inbox_size: int = INBOX_SIZE,
    ) -> None:
        self.session = session
        self.keys = keys
        self.name = check_name("node name", name)
        self.shutdown = shutdown if shutdown is not None else Shutdown()
        self.log = logging.getLogger(f"sspql.{name}")
        self.drops = DropLog(self.log)
        self._inbox: queue.SimpleQueue[tuple[int, str, object]] = queue.SimpleQueue()
        self._inbox_size = inbox_size
        self._kinds: dict[str, type[Message]] = {}
        self._declared: list[
            zenoh.Subscriber[None] | zenoh.Queryable[None] | zenoh.MatchingListener[None]
        ] = []
        self._publishers: dict[tuple[str, bool], zenoh.Publisher] = {}  # by (key, express)
        self._matching: dict[str, bool] = {}
        self._status_due = 0.0
        self._token = session.liveliness().declare_token(keys.alive(name))
        self.shutdown.on_request(lambda: self._inbox.put_nowait((_WAKE, "", None)))

    # -- inputs --
    def _expect(self, key: str, kind: type[Message]) -> None:
        """Register ``kind`` as the one message type accepted on ``key``."""
        known = self._kinds.setdefault(key, kind)
        if known is not kind:
            raise ValueError(f"{key!r} already carries {known.__name__}, not {kind.__name__}")

    def subscribe(self, key: str, kind: type[Message]) -> None:
        """Deliver samples on ``key`` that validate as ``kind`` as :class:`Received` events."""
        self._expect(key, kind)
        self._declared.append(
            self.session.declare_subscriber(key, lambda sample: self._push(_SAMPLE, key, sample))
        )

    def serve(self, key: str, kind: type[Message]) -> None:
        """Deliver queries on ``key`` whose payload validates as ``kind`` as :class:`Request`."""
        self._expect(key, kind)
        self._declared.append(
            self.session.declare_queryable(key, lambda query: self._push(_QUERY, key, query))
        )

    def serve_constant(self, key: str, message: Message) -> None:
        """Answer every query on ``key`` with ``message`` straight from Zenoh's thread.

        Safe in a callback: the reply is pre-encoded and sending it does not wait on the loop.
        """
        payload = encode(message)

        def answer(query: zenoh.Query) -> None:
            with query:
                query.reply(key, payload)

        self._declared.append(self.session.declare_queryable(key, answer))

    def ask(
        self, key: str, message: Message | None, reply_kind: type[Message], timeout_s: float
    ) -> None:
        """Query ``key`` with ``message`` (None: no payload) without waiting: each valid reply
        arrives later as a :class:`Received` event on ``key``; an error reply is counted and
        logged as a drop. Nothing arrives if no queryable answers within ``timeout_s``: the
        caller retries."""
        self._expect(key, reply_kind)
        self.session.get(
            key,
            lambda reply: self._push(_REPLY, key, reply),
            payload=None if message is None else encode(message),
            timeout=timeout_s,
        )

    def watch_liveliness(self) -> None:
        """Deliver appearance and loss of every other node's token as :class:`Presence` events.

        Tokens already present are reported at once (``history``).
        """
        self._declared.append(
            self.session.liveliness().declare_subscriber(
                self.keys.alive_all,
                lambda sample: self._push(_PRESENCE, str(sample.key_expr), sample.kind),
                history=True,
            )
        )

    def _push(self, kind: int, key: str, item: object) -> None:
        """Zenoh-thread side: enqueue without blocking; count the sample if the inbox is full."""
        if self._inbox.qsize() < self._inbox_size:
            self._inbox.put_nowait((kind, key, item))
            return
        self.drops.record(key, OVERFLOW)
        if isinstance(item, zenoh.Query):
            item.drop()

    def next_event(self, timeout: float) -> Event | None:
        """The next valid event, or None when ``timeout`` (s) passes without one or a stop is
        requested."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            try:
                if remaining > 0:
                    kind, key, item = self._inbox.get(timeout=remaining)
                else:
                    kind, key, item = self._inbox.get_nowait()
            except queue.Empty:
                return None
            if kind == _WAKE:
                return None
            event = self._validate(kind, key, item)
            if event is not None:
                return event

    def _validate(self, kind: int, key: str, item: object) -> Event | None:
        if kind == _PRESENCE:
            assert isinstance(item, zenoh.SampleKind)
            try:
                node = self.keys.node_of(key)
            except ValueError as error:
                self.drops.record(key, str(error))
                return None
            return None if node == self.name else Presence(node, item == zenoh.SampleKind.PUT)
        if kind == _REPLY:
            assert isinstance(item, zenoh.Reply)
            if item.ok is None:
                failure = item.err
                text = "" if failure is None else str(failure.payload.to_bytes())
                self.drops.record(key, f"error reply: {text}")
                return None
            item = item.ok
        if kind in (_SAMPLE, _REPLY):
            assert isinstance(item, zenoh.Sample)
            message = self._decode(key, item.payload, str(item.key_expr))
            return None if message is None else Received(key, message)
        assert isinstance(item, zenoh.Query)
        message = self._decode(key, item.payload, key)
        if message is None:
            with item:
                item.reply_err(b"malformed request")
            return None
        return Request(key, message, item)

    def _decode(self, key: str, payload: zenoh.ZBytes | None, actual_key: str) -> Message | None:
        """The message of ``payload`` or None (counted on ``key``, logged with ``actual_key``)."""
        if payload is None:
            self.drops.record(key, f"{actual_key}: no payload")
            return None
        if len(payload) > MAX_PAYLOAD_BYTES:  # refuse before copying it out of Zenoh
            self.drops.record(key, f"{actual_key}: {len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
            return None
        try:
            return decode(payload.to_bytes(), self._kinds[key])
        except MessageError as error:
            self.drops.record(key, f"{actual_key}: {error}")
            return None

    # -- outputs --
    def publish(self, key: str, message: Message) -> None:
        """Publish ``message`` on ``key``, sent at once (Zenoh "express": no batching delay;
        samples on different keys may still arrive in any order)."""
        self._put(key, message, express=True)

    def publish_together(self, samples: Sequence[tuple[str, Message]]) -> None:
        """Publish each ``(key, message)`` of ``samples`` (e.g. one tick's sensor readings) in
        one Zenoh batch: all but the last are queued without waking Zenoh's sender, and the
        last, express, sends the batch. Cheaper than a :meth:`publish` each and as prompt.

        Samples on keys no subscriber matches right now are neither encoded nor sent (Zenoh
        would drop them anyway: there is no history), so a tick's readings cost nothing on
        keys nobody listens to, e.g. the lockstep base's per-interface keys."""
        wanted = [(key, message) for key, message in samples if self._matched(key)]
        last = len(wanted) - 1
        for index, (key, message) in enumerate(wanted):
            self._put(key, message, express=index == last)

    def _matched(self, key: str) -> bool:
        """Whether a subscriber matches ``key`` now, as a matching listener last said (asking
        Zenoh each time costs more than a small sample's encoding)."""
        matched = self._matching.get(key)
        if matched is None:
            publisher = self._publisher(key, express=False)

            def changed(status: zenoh.MatchingStatus) -> None:
                self._matching[key] = status.matching

            self._declared.append(publisher.declare_matching_listener(changed))
            status = publisher.matching_status  # a MatchingStatus (its stub says bool)
            matched = self._matching.setdefault(key, bool(getattr(status, "matching", status)))
        return matched

    def _publisher(self, key: str, *, express: bool) -> zenoh.Publisher:
        publisher = self._publishers.get((key, express))
        if publisher is None:
            publisher = self.session.declare_publisher(key, express=express)
            self._publishers[key, express] = publisher
        return publisher

    def _put(self, key: str, message: Message, *, express: bool) -> None:
        self._publisher(key, express=express).put(encode(message))

    def report(self, describe: Callable[[], str], now: float, *, force: bool = False) -> None:
        """Publish this node's :class:`NodeStatus` if a period passed since the last (or
        ``force``), its state line from ``describe()``; ``now`` is monotonic seconds."""
        if not force and now < self._status_due:
            return
        self._status_due = now + STATUS_PERIOD_S
        status = NodeStatus(
            node=self.name, state=describe(), dropped=self.drops.snapshot(), stamp=now
        )
        self.publish(self.keys.status(self.name), status)

    @property
    def stopping(self) -> bool:
        """True once shutdown was requested (signal or caller)."""
        return self.shutdown.requested

    def close(self) -> None:
        """Undeclare everything this node declared (its token last)."""
        for entity in self._declared:
            entity.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._token.undeclare()
        self._declared.clear()
        self._publishers.clear()


@contextlib.contextmanager
def open_node(
    zenoh_config: ZenohConfig,
    keys: Keys,
    name: str,
    *,
    stop: threading.Event | None = None,
) -> Iterator[Node]:
    """Open a session, declare the node and its token, and handle SIGINT/SIGTERM for the block.

    On exit everything is undeclared and the session closed, so the process never hangs on a
    declared callback. ``stop`` lets a caller (a test, a supervisor thread) end the loop too.
    """
    shutdown = Shutdown(stop)
    with shutdown.handling_signals(), open_session(zenoh_config) as session:
        node = Node(session, keys, name, shutdown=shutdown)
        try:
            yield node
        finally:
            node.close()
            if node.drops.counts:
                node.log.warning("malformed samples dropped, per key: %s", node.drops.snapshot())


class Served(Protocol):
    """A node's logic as :func:`serve` runs it between its inbox and its loop: no loop of its
    own, no sleeping. Times are monotonic seconds."""

    @property
    def finished(self) -> bool:
        """True once the node has nothing more to do (the loop ends)."""
        ...

    @property
    def state(self) -> str:
        """A one-line state for the node's status."""
        ...

    def work(self, now: float) -> float:
        """Do what is due at ``now``; how long the loop may then wait for an event (s)."""
        ...

    def handle(self, event: Event, now: float) -> None:
        """Act on one validated event of the node's inbox."""
        ...

    def close(self, now: float) -> None:
        """The exit path (motors stopped, device safe), also after an error."""
        ...


def serve(node: Node, served: Served, hooks: NodeHooks | None = None) -> None:
    """The loop of every node: run ``served`` on ``node`` until it is finished or a stop is
    requested (SIGINT/SIGTERM, the caller's ``stop``).

    ``hooks.ready`` first (the caller has declared everything), then per iteration: the
    watchdog kick, the due work, the wait for one event (at most :data:`POLL_S`) and its
    handling, the node's status (with ``hooks.status``). On the way out ``served.close``, then
    a last status, ``stopped``."""
    hooks = hooks or NodeHooks()
    describe = reporting(lambda: served.state, hooks.status)
    hooks.notify_ready()
    try:
        while not node.stopping and not served.finished:
            hooks.kick()
            now = time.monotonic()
            wait = served.work(now)
            event = node.next_event(max(0.0, min(wait, POLL_S)))
            if event is not None:
                served.handle(event, time.monotonic())
            node.report(describe, now)
    finally:
        served.close(time.monotonic())
        node.report(lambda: f"stopped; {served.state}", time.monotonic(), force=True)


@contextlib.contextmanager
def supervised() -> Iterator[NodeHooks]:
    """The hooks of a node's process under systemd's notify protocol when systemd started it
    (no-ops otherwise): READY once it serves, WATCHDOG from its loop, STATUS with its state
    line; STOPPING once the block is left (the run over, or failed). For every ``main``."""
    with Notifier.from_environment() as notifier:
        try:
            yield NodeHooks(ready=notifier.ready, watchdog=notifier.kick, status=notifier.status)
        finally:
            notifier.stopping()


def configure_logging(level: str = "INFO") -> None:
    """Log to stderr with timestamps and the node's logger name (for the ``main`` functions)."""
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )



def write_result(path: str | Path, result: msgspec.Struct) -> None:
    """Write a node's result struct as JSON to ``path`` atomically (write, then rename)."""
    write_atomically(path, msgspec.json.encode(result))
