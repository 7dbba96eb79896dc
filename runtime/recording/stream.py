"""The buffered stream of one process's part of a run's recording.

Logging must never stall control: per-tick and per-step rows (plain Python tuples of
the messages themselves) are appended to one queue, the only work on the control thread (no
lock, no clock, no encoding); a sender thread sorts them by :class:`Channel`, turns each
channel's rows into columns and sends them with ``send_columns`` in batches (every
``flush_rows`` rows or ``flush_seconds`` of wall time, so a viewer still sees the run live),
and everything still queued is sent when the recording closes. Each row is stamped with
the three timelines of :class:`Stamp`: simulated time, learning step and episode.
"""

from __future__ import annotations

import collections
import copyreg
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from runtime.recording.names import EPISODE, SIM_TIME, STEP

log = logging.getLogger(__name__)

CLOSE_TIMEOUT_S = 5.0
"""Longest wait for buffered data to reach its sink when a recording closes."""

MAX_QUEUED_ROWS = 1_000_000
"""Rows that may wait for the sender (a few hundred MB at most); past it rows are dropped."""

SWITCH_INTERVAL_S = 0.0001
"""GIL switch interval (s) while a sender thread runs. With Python's default (5 ms) a
rendering sender makes the control loop, and the Zenoh threads handing it samples, wait up to
5 ms per hand-over: measured, lockstep ran ~17% slower while recording, ~3% with 0.5 ms; at
0.1 ms a hand-over waits at most a tenth of a tick."""


class Stamp(NamedTuple):
    """When a row happened: simulated time (s) and, where the process knows them (the
    controller), the learning step and the task episode. The simulator knows only time."""

    sim_time: float
    step: int | None = None
    episode: int | None = None


def _stamp_reduced(stamp: Stamp) -> tuple[type[Stamp], tuple[float, int | None, int | None]]:
    return Stamp, (stamp.sim_time, stamp.step, stamp.episode)


copyreg.pickle(Stamp, _stamp_reduced)  # a named tuple pickles ~10x slower by default: stamps
# go to recorder processes with every row (runtime.recording.process)


Columns = Iterable[Any]
"""What an archetype's ``.columns(...)`` returns (rerun ``ComponentColumn`` objects)."""

Render = Callable[[list[Any]], Iterable[tuple[str, Columns]]]
"""Turns a batch of buffered rows into ``(entity path, columns)`` pairs, one partition per row."""


class Channel:
    """A buffer of rows of one kind (e.g. odometry poses) sent together with ``send_columns``.

    ``render`` receives the rows appended since the last flush, in order, and returns the
    columns for each entity it draws; each column must be partitioned into exactly one
    (possibly empty) batch per row. It runs on the recording's sender thread, so it may only
    read what does not change after construction. ``counters`` says whether rows carry step
    and episode.
    """

    def __init__(self, recording: Recording, render: Render, *, counters: bool) -> None:
        self._recording = recording
        self._render = render
        self._counters = counters

    def append(self, stamp: Stamp, row: Any) -> None:
        """Buffer one row; it is sent at the recording's next flush."""
        if not self._recording.enabled:
            return
        if self._counters and (stamp.step is None or stamp.episode is None):
            raise ValueError(f"this channel needs step and episode in its stamps, got {stamp}")
        self._recording._buffer(self, stamp, row)

    def send(self, stream: Any, rr: Any, stamps: list[Stamp], rows: list[Any]) -> None:
        """Render ``rows`` and send them with their time columns."""
        if not rows:
            return
        table = np.array(stamps, dtype=np.float64)  # (rows, 3); a missing counter is nan
        indexes = [rr.TimeColumn(SIM_TIME, duration=nanoseconds(table[:, 0]))]
        if self._counters:
            indexes.append(rr.TimeColumn(STEP, sequence=table[:, 1].astype(np.int64)))
            indexes.append(rr.TimeColumn(EPISODE, sequence=table[:, 2].astype(np.int64)))
        for path, columns in self._render(rows):
            stream.send_columns(path, indexes=indexes, columns=columns)


def nanoseconds(seconds: np.ndarray) -> np.ndarray:
    """Seconds as ``timedelta64[ns]``, rounded (rerun itself would truncate 0.3 s to 0.299...)."""
    return np.round(seconds * 1e9).astype(np.int64).astype("timedelta64[ns]")


class Recording:
    """One process's handle on the run's recording, or a disabled stand-in doing nothing.

    ``sdk`` is the rerun module for recorders to build archetypes with (None when
    disabled). Buffered rows are rendered and sent by a sender thread, woken every
    ``flush_rows`` rows, ``flush_seconds`` of wall time or :meth:`flush`: in a node that waits
    for its peer between ticks the work happens while it waits. Use the recording as a context
    manager, or call :meth:`close`, so the last rows are sent and the file gets its footer.
    """

    def __init__(
        self,
        stream: Any = None,
        sdk: Any = None,
        *,
        target: str = "off",
        flush_rows: int = 5000,
        flush_seconds: float = 1.0,
    ) -> None:
        if flush_rows < 1 or not flush_seconds > 0.0:
            raise ValueError(
                f"flush_rows must be >= 1 and flush_seconds > 0, got {flush_rows}, {flush_seconds}"
            )
        self.stream = stream
        self.sdk = sdk
        self.target = target
        """Human-readable sink: a file path, a viewer address or ``off``."""
        self.enabled = stream is not None
        self._lock = threading.Lock()
        self._sending = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._channels: list[Channel] = []
        self._queue: collections.deque[tuple[Channel | str, Stamp, Any]] = collections.deque()
        """Rows (channel, stamp, row) and single rows (path, stamp, build), in order: the
        control thread appends, the sender pops (both atomic: no lock on the tick path)."""
        self.dropped = 0
        """Rows refused because :data:`MAX_QUEUED_ROWS` were waiting (the sender fell behind)."""
        self._flush_rows = flush_rows
        self._flush_seconds = flush_seconds
        self._sender: threading.Thread | None = None
        self._switch_interval = sys.getswitchinterval()
        if self.enabled:
            sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
            self._sender = threading.Thread(target=self._send_loop, name="rerun-send", daemon=True)
            self._sender.start()

    @property
    def recording_id(self) -> str | None:
        """The shared recording id, or None when disabled."""
        return str(self.stream.get_recording_id()) if self.enabled else None

    def channel(self, render: Render, *, counters: bool = True) -> Channel:
        """A new row buffer drawn by ``render`` (see :class:`Channel`)."""
        channel = Channel(self, render, counters=counters)
        with self._lock:
            self._channels.append(channel)
        return channel

    def static(self, path: str, *archetypes: Any) -> None:
        """Log geometry that never changes (walls, cells) once, outside every timeline."""
        if self.enabled:
            self.stream.log(path, *archetypes, static=True)

    def log(self, path: str, stamp: Stamp, build: Callable[[], Sequence[Any]]) -> None:
        """Log one row at ``stamp``: the archetypes ``build`` returns, built and sent on the
        sender thread (for rare or bulky rows, e.g. a Q table; ``build`` must only read data
        nobody changes afterwards: pass copies)."""
        if not self.enabled:
            return
        self._enqueue((path, stamp, build))
        self._wake.set()

    def _log_now(self, path: str, stamp: Stamp, archetypes: Sequence[Any]) -> None:
        # rerun's time is per thread: set all three so none is left from an earlier row
        self.stream.reset_time()
        self.stream.set_time(SIM_TIME, duration=nanoseconds(np.array([stamp.sim_time]))[0])
        if stamp.step is not None:
            self.stream.set_time(STEP, sequence=stamp.step)
        if stamp.episode is not None:
            self.stream.set_time(EPISODE, sequence=stamp.episode)
        self.stream.log(path, *archetypes)

    def _buffer(self, channel: Channel, stamp: Stamp, row: Any) -> None:
        """Queue a channel's row (the only work on the control thread: one append); wake the
        sender once ``flush_rows`` rows wait (it also wakes every ``flush_seconds``)."""
        self._enqueue((channel, stamp, row))
        if len(self._queue) >= self._flush_rows:
            self._wake.set()

    def _enqueue(self, item: tuple[Channel | str, Stamp, Any]) -> None:
        if len(self._queue) >= MAX_QUEUED_ROWS:  # never block control, never grow unbounded
            if not self.dropped:
                log.warning("Rerun: %d rows wait to be sent; dropping rows until it catches up",
                            MAX_QUEUED_ROWS)
            self.dropped += 1
            return
        self._queue.append(item)

    def flush(self) -> None:
        """Have everything buffered sent soon (on the sender thread; returns at once)."""
        if self.enabled:
            self._wake.set()

    def _send_pending(self) -> None:
        """Take every queued row (as many as there are now: appends may go on meanwhile),
        render each channel's rows together and send them, then the single rows."""
        with self._sending:
            queue = self._queue
            batches: dict[Channel, tuple[list[Stamp], list[Any]]] = {
                channel: ([], []) for channel in self._channels
            }
            singles: list[tuple[str, Stamp, Callable[[], Sequence[Any]]]] = []
            for _ in range(len(queue)):
                where, stamp, row = queue.popleft()
                if isinstance(where, Channel):
                    stamps, rows = batches.setdefault(where, ([], []))
                    stamps.append(stamp)
                    rows.append(row)
                else:
                    singles.append((where, stamp, row))
            for channel, (stamps, rows) in batches.items():
                channel.send(self.stream, self.sdk, stamps, rows)
                time.sleep(0)  # hand the GIL to a waiting control loop between batches
            for path, stamp, build in singles:
                self._log_now(path, stamp, build())

    def _send_loop(self) -> None:
        while not self._closing:
            self._wake.wait(self._flush_seconds)
            self._wake.clear()
            try:
                self._send_pending()
            except Exception:  # a recorder's bug must not stop control: stop recording
                log.exception("Rerun: sending failed; recording stops here, control goes on")
                self.enabled = False
                return

    def close(self) -> None:
        """Send what is buffered, wait for it to reach the sink and close the sink."""
        if self._sender is None or self._closing:
            return
        self._closing = True
        self._wake.set()
        self._sender.join()
        if self.enabled:  # the sender did not fail
            self._send_pending()
        try:
            self.stream.flush(timeout_sec=CLOSE_TIMEOUT_S)
        except RuntimeError as error:  # a viewer that went away: nothing more to do
            log.warning("Rerun: not all data reached %s: %s", self.target, error)
        self.stream.disconnect()
        self.enabled = False
        sys.setswitchinterval(self._switch_interval)

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
