"""A node's recorders in a process of their own, so recording never competes with control.

A recorder thread inside a node (:class:`~runtime.recording.stream.Recording`'s sender) still
shares the node's interpreter lock: while it renders a batch and rerun encodes it, every
hand-over on the node's critical path (Zenoh's thread giving a sample to the loop, the loop
waking) waits for it, and its processor time is taken from the node's. Here the node only
queues each call to its recorder (method name and arguments, one deque append on the
control thread); a forwarder thread pickles them in small chunks (so it never holds the lock
for long) and writes them to a pipe; a child process, started with ``spawn`` (no fork of a
process running Zenoh's threads) and :data:`NICENESS` steps nicer than the node, builds the
real recorder from a picklable factory, opens the sink there and replays the calls in order.
What reaches the recording is exactly what an in-process recorder would have logged.

Arguments must not change after the call (messages, stamps, numbers, tuples, copies): they
are pickled later, on the forwarder thread. Closing sends everything still queued and waits
for the child to finish writing (the run's last rows are never lost). Recording never stops
control: a child that fails or is gone is logged once, and later calls are dropped.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from runtime.recording.sinks import init, parse_sink
from runtime.recording.stream import MAX_QUEUED_ROWS, Recording

log = logging.getLogger(__name__)

NICENESS = 5
"""How much nicer (lower priority) than its node the recorder process runs: on a busy machine
the nodes get the processor first, and the recorder catches up while they wait."""

CHUNK = 16
"""Calls pickled and written together: small enough that the forwarder holds the node's
interpreter lock a few tens of microseconds at a time."""

FORWARD_S = 0.2
"""Longest time a queued call waits before the forwarder sends it (a viewer sees the run
live; the child batches its own rendering as an in-process recording does)."""

START_TIMEOUT_S = 60.0
"""Longest wait at start for the recorder process to be ready (its imports, the sink open):
the node starts serving after that, so the recorder's start-up never competes with the run."""

CLOSE_TIMEOUT_S = 120.0
"""Longest wait at close for the recorder process to render and write what it was sent."""


@dataclass(frozen=True, slots=True)
class RecordingSpec:
    """Where a node's part of the run's recording goes (picklable: the child opens it):
    application id, recording id, sink text and output directory, as
    :func:`runtime.recording.sinks.init` takes them."""

    app_id: str
    recording_id: str
    sink: str
    out_dir: str | None = None

    def open(self) -> Recording:
        """Open the sink in this process (the recorder process)."""
        return init(self.app_id, self.recording_id, self.sink, out_dir=self.out_dir)


Factory = Callable[[Recording], Any]
"""Builds the real recorder over an open recording, in the recorder process (picklable: a
module-level function or a ``functools.partial`` of one)."""


class RemoteRecording:
    """A node's part of a run's recording, drawn by recorder processes (:meth:`start`); a
    disabled stand-in when the sink is ``off``. Use it as a context manager, or call
    :meth:`close`, so every recorder process finishes its file."""

    def __init__(self, spec: RecordingSpec) -> None:
        self.spec = spec
        self.enabled = parse_sink(spec.sink).kind != "off"
        self._recorders: list[RecorderProcess] = []
        self.cpu_s = 0.0
        """Processor time (s) of the recorder processes once started, after :meth:`close`."""

    def start(self, factory: Factory) -> RecorderProcess:
        """A recorder process built by ``factory``; its :meth:`RecorderProcess.call` is what
        the node's hooks call."""
        if not self.enabled:
            raise RuntimeError("recording is off: there is no recorder process to start")
        recorder = RecorderProcess(self.spec, factory)
        self._recorders.append(recorder)
        return recorder

    def close(self) -> None:
        """Close every recorder process started (each waits for its child to finish)."""
        for recorder in self._recorders:
            recorder.close()
            self.cpu_s += recorder.cpu_s
        self._recorders.clear()

    def __enter__(self) -> RemoteRecording:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class RecorderProcess:
    """The node's end of one recorder process: :meth:`call` queues, a forwarder thread
    sends, the child replays on the recorder its factory built."""

    def __init__(self, spec: RecordingSpec, factory: Factory) -> None:
        context = multiprocessing.get_context("spawn")
        receiving, self._conn = context.Pipe(duplex=False)
        self._report, reporting = context.Pipe(duplex=False)
        self._child = context.Process(
            target=_serve, args=(receiving, reporting, spec, factory, os.nice(0) + NICENESS),
            name="sspql-recorder", daemon=True,
        )
        self._child.start()
        receiving.close()
        reporting.close()
        with contextlib.suppress(OSError, EOFError):  # its start-up is the node's, not the run's
            if self._report.poll(START_TIMEOUT_S):
                self._report.recv()
        self.cpu_s = 0.0
        """Processor time (s) the recorder process took once started (its imports and the
        sink's opening left out), known after :meth:`close`."""
        self._queue: collections.deque[tuple[str, tuple[Any, ...], dict[str, Any]]] = (
            collections.deque())
        self._wake = threading.Event()
        self._closing = False
        self.failed = False
        self.dropped = 0
        """Calls refused because :data:`MAX_QUEUED_ROWS` were waiting (the child fell behind)."""
        self._forwarder = threading.Thread(target=self._forward, name="recorder-forward",
                                           daemon=True)
        self._forwarder.start()

    def call(self, method: str, *args: Any, **kwargs: Any) -> None:
        """Have the recorder run ``method(*args, **kwargs)`` (the only work on the control
        thread: one append)."""
        if self.failed or self._closing:
            return
        if len(self._queue) >= MAX_QUEUED_ROWS:
            self.dropped += 1
            return
        self._queue.append((method, args, kwargs))

    def _forward(self) -> None:
        queue = self._queue
        while True:
            self._wake.wait(FORWARD_S)
            self._wake.clear()
            closing = self._closing  # read before draining: nothing is queued after it
            try:
                while queue:
                    chunk = [queue.popleft() for _ in range(min(len(queue), CHUNK))]
                    self._conn.send(chunk)  # pickled holding the lock, written releasing it
                    time.sleep(0)  # let a waiting control loop have the lock between chunks
            except (OSError, EOFError) as error:  # the child is gone
                log.warning("recorder process failed (%s); recording stops, control goes on",
                            error)
                self.failed = True
                queue.clear()
                return
            if closing:
                return

    def close(self) -> None:
        """Send what is queued, tell the child to finish and wait for it."""
        if self._closing:
            return
        self._closing = True
        self._wake.set()
        self._forwarder.join()
        with contextlib.suppress(OSError):
            self._conn.close()  # the child reads the end of the pipe and closes its sink
        with contextlib.suppress(OSError, EOFError):
            if self._report.poll(CLOSE_TIMEOUT_S):
                self.cpu_s = float(self._report.recv())
        self._report.close()
        self._child.join(CLOSE_TIMEOUT_S)
        if self._child.is_alive():
            log.warning("recorder process still writing after %g s: stopped",
                        CLOSE_TIMEOUT_S)
            self._child.terminate()
            self._child.join()
        if self.dropped:
            log.warning("recorder process fell behind: %d calls dropped", self.dropped)


def _serve(conn: Connection, report: Connection, spec: RecordingSpec, factory: Factory,
           niceness: int) -> None:
    """The recorder process: replay every call received on the recorder ``factory`` builds,
    until the node closes the pipe, then close the recording and ``report`` the processor
    time that took. Signals are the node's business (it stops, then closes the pipe):
    SIGINT and SIGTERM are ignored here."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(max(0, niceness - os.nice(0)))
    logging.basicConfig(level="WARNING",
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    with spec.open() as recording:
        recorder = factory(recording)
        report.send("ready")
        started = time.process_time()
        while True:
            try:
                chunk = conn.recv()
            except EOFError:
                break
            for method, args, kwargs in chunk:
                getattr(recorder, method)(*args, **kwargs)
    conn.close()
    report.send(time.process_time() - started)
    report.close()

