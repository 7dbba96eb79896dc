"""The run log: a compact, exact record of what the controller saw, did and learned.

Rerun's ``.rrd`` holds drawings (float32 geometry, only the sonar rays that saw something, no
commands), so tools that want the data itself read this instead: ``sspql export mcap`` turns
it into ROS 2 messages (:mod:`controller.ros2`). The controller writes it from its recording
hook (:class:`RunRecorder`, fed by ``controller.recorder.TaskRecording``), so a run on the
robot logs the real drivers' samples exactly as a simulated run logs the simulator's.

Format: a sequence of frames, each ``MAGIC | length u32 | crc32 u32 | payload``, little
endian; the payload is one msgpack-encoded :data:`Row` (the interface messages are embedded
as they arrived: values exact, times the samples' own stamps). Encoding a tick costs a few
microseconds on the control thread; frames are buffered and written every
:data:`FLUSH_BYTES` or :data:`FLUSH_S` of wall time, at every episode end and at close, so a
crash loses at most that much. A reader skips damaged frames (bad magic, length or checksum)
by searching for the next magic, and stops at a half-written last frame
(:func:`read_rows`): whatever is readable is read, and memory stays flat in the log's length.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import struct
import time
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
import numpy.typing as npt

from controller.results import EpisodeRecord
from interfaces.messages import BlobList, CmdVel, Odometry, SonarGeometry, SonarScan
from runtime.recording.stream import Stamp

log = logging.getLogger(__name__)

RUNLOG_FILE = "runlog.bin"
"""File name of the run log inside a run's output directory."""

VERSION = 1
"""Format version, in the first row (:class:`Start`)."""

MAGIC = b"SQL\x01"
"""Starts every frame; a reader resynchronises on it after damage."""

FRAME = struct.Struct("<4sII")
"""Frame header: magic, payload length (bytes), CRC-32 of the payload."""

MAX_ROW_BYTES = 16 * 1024 * 1024
"""A longer length field is damage, not a row (the largest row, a Q table, is ~30 KB)."""

FLUSH_BYTES = 64 * 1024
FLUSH_S = 1.0
"""Buffered frames go to the file after this many bytes or seconds (wall time)."""

Moments = tuple[float, float, float, float, float]
"""An estimate: x, y (m), var_x, cov_xy, var_y (m^2), odometry frame."""


class Row(msgspec.Struct, frozen=True, tag=True, array_like=True):
    """Base of every row: when it happened (run time s, learning step, task episode)."""

    at: Stamp


class Start(Row, frozen=True):
    """First row: the format version and the wall clock (Unix s) when the log was opened."""

    version: int
    wall_clock: float


class Geometry(Row, frozen=True):
    """Where the sensors are on the robot: the sonar ring (as its driver says), the sonars'
    mounting radius (m) and the camera's field of view (rad)."""

    sonar: SonarGeometry
    mount_radius: float
    camera_fov: float


class Tick(Row, frozen=True):
    """One control tick: odometry, the sonar scan and the camera frame that are new since the
    last tick (None: none new; in real time a scan serves several ticks) and the command it
    answered with (None: not answered, the episode ended)."""

    odom: Odometry
    scan: SonarScan | None
    blobs: BlobList | None
    command: CmdVel | None


class Estimates(Row, frozen=True):
    """The filtered box and goal (None: not seen yet)."""

    box: Moments | None
    goal: Moments | None


class SubtaskChange(Row, frozen=True):
    """The task entered ``subtask``."""

    subtask: str


class Step(Row, frozen=True):
    """One learning step as the learner saw it (states in the sub-task's own numbering)."""

    subtask: str
    s: int
    a: int
    r: float
    s_next: int
    terminated: bool


class TaskState(Row, frozen=True):
    """The full discrete state (0..431) and the robot's task-frame pose (m, m, rad)."""

    state: int
    x: float
    y: float
    theta: float


class TaskFrame(Row, frozen=True):
    """The task frame in the odometry frame: origin at the estimated box, x to the goal (m)."""

    box: tuple[float, float]
    goal: tuple[float, float]


class Values(Row, frozen=True):
    """Q(s, .) and Vssp(s, .) of the state a step led to, one value per action."""

    q: list[float]
    vssp: list[float]


class Plan(Row, frozen=True):
    """The stochastic shortest path from the current state: full state ids, the task-frame
    point (m) drawn for each, its Vssp and its eq. 1 cost (inf: no path)."""

    states: list[int]
    points: list[tuple[float, float]]
    value: float
    cost: float


class SubtaskEnd(Row, frozen=True):
    """A sub-task episode ended after ``steps`` learning steps (``ticks`` control periods)."""

    subtask: str
    steps: int
    ticks: int
    outcome: str
    learned: bool


class Model(Row, frozen=True):
    """At a learned sub-task's episode end: its transition graph's edges (full state ids, any
    action, repeats and self-loops kept) and its Q table (states x actions)."""

    subtask: str
    state: list[int]
    next_state: list[int]
    q_table: list[list[float]]


class Result(Row, frozen=True):
    """A whole-task episode ended (the line the controller appends to its episodes file)."""

    record: EpisodeRecord


class End(Row, frozen=True):
    """Last row of a log closed cleanly (its absence: the writer stopped mid-run)."""


AnyRow = (Start | Geometry | Tick | Estimates | SubtaskChange | Step | TaskState | TaskFrame
          | Values | Plan | SubtaskEnd | Model | Result | End)
"""Every kind of row, as the decoder takes them."""


# -- writing ---------------------------------------------------------------------------------


class RunLogWriter:
    """Appends rows to a run log file; :meth:`close` (or leaving the ``with``) ends it.

    An existing file is appended to, never replaced: a controller restarted on the robot
    adds a session (from its :class:`Start` row) to the same log, and readers skip a crashed
    session's half-written last row as damage. (``sspql sim`` starts each run's log afresh.)

    Logging must never stop control: when the file cannot be written any more (a full disk),
    one warning is logged and the rows after it are dropped."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = self.path.open("ab")
        self._encoder = msgspec.msgpack.Encoder()
        self._buffer = bytearray()
        self._first_pending = 0.0
        self._last: Stamp = Stamp(0.0, 0, 0)
        self.write(Start(Stamp(0.0, 0, 0), VERSION, time.time()))

    @property
    def last(self) -> Stamp:
        """The stamp of the latest row written (rows without a tick of their own use it)."""
        return self._last

    def write(self, row: Row) -> None:
        """Buffer one row; the buffer goes to the file when full or old enough."""
        if self._file.closed:
            return
        payload = self._encoder.encode(row)
        if not self._buffer:
            self._first_pending = time.monotonic()
        self._buffer += FRAME.pack(MAGIC, len(payload), zlib.crc32(payload))
        self._buffer += payload
        self._last = row.at
        if (len(self._buffer) >= FLUSH_BYTES
                or time.monotonic() - self._first_pending >= FLUSH_S):
            self.flush()

    def flush(self) -> None:
        """Hand everything buffered to the operating system (a crash of this process then
        loses nothing of it)."""
        if self._buffer and not self._file.closed:
            try:
                self._file.write(self._buffer)
                self._file.flush()
            except OSError as error:
                log.warning("run log %s: cannot write (%s); it ends here, control goes on",
                            self.path, error.strerror or error)
                with contextlib.suppress(OSError):
                    self._file.close()
            self._buffer.clear()

    def close(self) -> None:
        """Write the :class:`End` row and close the file."""
        if self._file.closed:
            return
        self.write(End(self._last))
        self.flush()
        self._file.close()

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class RunRecorder:
    """The recorder interface of ``controller.recorder.ControllerRecorder`` writing rows of
    a run log: every value as it was, nothing drawn. ``positions`` (states x 2, m) are the
    task-frame points standing for each full state id (``controller.recorder.state_positions``),
    so readers that know nothing of the discretiser can draw a plan's path; ``mount_radius``
    (m) and ``camera_fov`` (rad) go with the sonar geometry into :class:`Geometry`."""

    enabled = True

    def __init__(self, writer: RunLogWriter, positions: np.ndarray, *, mount_radius: float,
                 camera_fov: float) -> None:
        self._writer = writer
        self._positions = positions
        self._mount_radius = mount_radius
        self._camera_fov = camera_fov
        self._subtask = ""
        self._scan: SonarScan | None = None

    def tick(self, at: Stamp, odom: Odometry, scan: SonarScan | None, blobs: BlobList | None,
             command: CmdVel | None = None) -> None:
        fresh = scan if scan is not self._scan else None  # the same sample: logged once
        self._scan = scan
        self._writer.write(Tick(at, odom, fresh, blobs, command))

    def estimates(self, at: Stamp, box: Any, goal: Any) -> None:
        self._writer.write(Estimates(at, moments(box), moments(goal)))

    def subtask(self, at: Stamp, subtask: str) -> None:
        if subtask != self._subtask:
            self._subtask = subtask
            self._writer.write(SubtaskChange(at, subtask))

    def transition(self, at: Stamp, subtask: str, s: int, a: int, r: float, s_next: int,
                   terminated: bool) -> None:
        self._writer.write(Step(at, subtask, s, a, r, s_next, terminated))

    def episode_steps(self, at: Stamp, approach: int, turn: int) -> None:
        """Not logged: the :class:`Step` rows and their episodes give these counts."""

    def task_state(self, at: Stamp, state: int, pose: tuple[float, float, float]) -> None:
        self._writer.write(TaskState(at, state, *pose))

    def task_frame(self, at: Stamp, box: tuple[float, float], goal: tuple[float, float]) -> None:
        self._writer.write(TaskFrame(at, box, goal))

    def values(self, at: Stamp, q: Sequence[float], vssp: Sequence[float]) -> None:
        self._writer.write(Values(at, list(q), list(vssp)))

    def plan(self, at: Stamp, path: Sequence[int], value: float, cost: float) -> None:
        points = [(float(x), float(y)) for x, y in self._positions[list(path)]] if path else []
        self._writer.write(Plan(at, [int(s) for s in path], points, value, cost))

    def episode_end(self, at: Stamp, subtask: str, steps: int, ticks: int, outcome: str, *,
                    learned: bool) -> None:
        self._writer.write(SubtaskEnd(at, subtask, steps, ticks, outcome, learned))
        self._writer.flush()

    def model(self, at: Stamp, subtask: str, state: npt.ArrayLike, next_state: npt.ArrayLike,
              q_table: npt.ArrayLike) -> None:
        self._writer.write(Model(
            at, subtask, np.asarray(state, dtype=np.int64).tolist(),
            np.asarray(next_state, dtype=np.int64).tolist(),
            np.asarray(q_table, dtype=np.float64).tolist()))

    def geometry(self, at: Stamp, geometry: SonarGeometry) -> None:
        self._writer.write(Geometry(at, geometry, self._mount_radius, self._camera_fov))

    def result(self, at: Stamp, record: EpisodeRecord) -> None:
        self._writer.write(Result(at, record))
        self._writer.flush()


def moments(estimate: Any) -> Moments | None:
    """(x, y, var_x, cov_xy, var_y) of an estimate with ``x``, ``y`` and a 2x2
    ``covariance``, or None."""
    if estimate is None:
        return None
    a, b, _, d = np.asarray(estimate.covariance, dtype=np.float64).ravel().tolist()
    return (float(estimate.x), float(estimate.y), a, b, d)


# -- reading ---------------------------------------------------------------------------------


@dataclass
class ReadReport:
    """What reading a log met: rows read, damaged bytes skipped (and where the first damage
    was), a half-written tail, whether it ended cleanly with :class:`End`."""

    rows: int = 0
    skipped_bytes: int = 0
    damaged_at: list[int] = field(default_factory=list)
    truncated_bytes: int = 0
    ended: bool = False

    def problem(self) -> str:
        """One line on what was wrong with the log ('' when nothing was)."""
        parts = []
        if self.skipped_bytes:
            parts.append(f"{self.skipped_bytes} damaged bytes skipped "
                         f"({len(self.damaged_at)} places, first at byte {self.damaged_at[0]})")
        if self.truncated_bytes:
            parts.append(f"a half-written last row ({self.truncated_bytes} bytes) left out")
        if not self.ended and not self.truncated_bytes:
            parts.append("it has no end row (its writer stopped mid-run)")
        return "; ".join(parts)


READ_BLOCK = 1024 * 1024
"""Bytes read from the file at a time."""


class RowReader:
    """Reads the rows of a run log incrementally: :meth:`rows` yields what the file holds
    now and can be called again later for rows appended since (``--follow``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: IO[bytes] = self.path.open("rb")
        self._decoder = msgspec.msgpack.Decoder(AnyRow)
        self._buffer = b""
        self._offset = 0
        """File offset of ``_buffer[0]``."""
        self._damaged = False
        """Whether the bytes just skipped continue a damaged stretch already reported."""
        self.report = ReadReport()

    @property
    def position(self) -> int:
        """Bytes of the file read so far."""
        return self._file.tell()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RowReader:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def rows(self, *, final: bool = True) -> Iterator[AnyRow]:
        """Every complete row available now, skipping damage. A frame running past the end
        of the file is kept for the next call unless ``final`` (the writer is done): then
        it is damage if a frame follows it, else the half-written tail (:meth:`finish`)."""
        while True:
            block = self._file.read(READ_BLOCK)
            if block:
                self._buffer += block
            yield from self._frames(final=final and not block)
            if not block:
                return

    def finish(self) -> ReadReport:
        """The report, counting whatever partial frame remains as a half-written tail."""
        self.report.truncated_bytes = len(self._buffer)
        return self.report

    def _frames(self, *, final: bool) -> Iterator[AnyRow]:
        buffer, position = self._buffer, 0
        while len(buffer) - position >= FRAME.size:
            magic, length, crc = FRAME.unpack_from(buffer, position)
            end = position + FRAME.size + length
            if magic != MAGIC or length > MAX_ROW_BYTES:
                position = self._resync(buffer, position)
                continue
            if end > len(buffer):
                if final and buffer.find(MAGIC, position + 1) >= 0:
                    position = self._resync(buffer, position)  # a damaged length
                    continue
                break  # not written yet (or never will be)
            payload = buffer[position + FRAME.size:end]
            row = self._decode(payload) if zlib.crc32(payload) == crc else None
            if row is None:
                position = self._resync(buffer, position)
                continue
            position = end
            self._damaged = False
            self.report.rows += 1
            if isinstance(row, End):
                self.report.ended = True
            yield row
        self._offset += position
        self._buffer = buffer[position:]

    def _decode(self, payload: bytes) -> AnyRow | None:
        try:
            return self._decoder.decode(payload)
        except msgspec.DecodeError:
            return None

    def _resync(self, buffer: bytes, position: int) -> int:
        """Skip damage at ``position``: to the next magic, or all but a possible partial
        magic at the end of what is read so far."""
        found = buffer.find(MAGIC, position + 1)
        target = found if found >= 0 else max(position + 1, len(buffer) - len(MAGIC) + 1)
        if not self._damaged:
            self.report.damaged_at.append(self._offset + position)
            self._damaged = True
        self.report.skipped_bytes += target - position
        return target


def read_rows(path: str | Path) -> tuple[list[AnyRow], ReadReport]:
    """Every readable row of a (small) log and the report: for tests and tools that want
    them all at once; large logs are read with :class:`RowReader`."""
    with RowReader(path) as reader:
        rows = list(reader.rows())
        return rows, reader.finish()


# -- command-line flags of the controller ------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--runlog FILE`` to a controller's parser."""
    parser.add_argument("--runlog", default="", metavar="FILE",
                        help=f"write the run log here (e.g. DIR/{RUNLOG_FILE}; default: none)")


@contextlib.contextmanager
def from_arguments(args: argparse.Namespace) -> Iterator[RunLogWriter | None]:
    """The writer ``--runlog`` asks for (None without one), closed on leaving."""
    if not args.runlog:
        yield None
        return
    try:
        writer = RunLogWriter(args.runlog)
    except OSError as error:
        log.warning("run log is off: cannot write %s (%s). Control goes on without it.",
                    args.runlog, error.strerror or error)
        yield None
        return
    with writer:
        yield writer
