"""Rerun recording set-up shared by every process of a run.

One run is one recording: every process calls :func:`init` with the same application id and
recording id (the launcher makes one with :func:`new_recording_id` and hands it to each
process), so the viewer shows them as one recording. The sink says where the data goes:

- ``file[:PATH]``: an ``.rrd`` file, by default ``DIR/recording.rrd`` in the run's output
  directory. Two processes cannot write one ``.rrd`` (each writes its own stream header and
  footer; tried: the result does not decode), so under the launcher each process writes its
  part ``DIR/recording.<role>.rrd`` and the launcher joins the parts into
  ``DIR/recording.rrd`` (``rerun rrd merge``) when the run ends: :class:`RunRecording`.
- ``connect[:ADDR]``: stream to a running viewer (``HOST:PORT``, ``PORT`` or a
  ``rerun+http://HOST:PORT/proxy`` URL; default ``127.0.0.1:9876``).
- ``off``: nothing is recorded.

Recording must never stop control: when rerun cannot be imported, the output file cannot be
written or no viewer listens (rerun's own connect blocks for 5 s), :func:`init` logs one
warning and returns a disabled :class:`Recording` whose methods do nothing.

Logging must never stall control either: per-tick and per-step rows (plain Python tuples of
the messages themselves) are appended to one queue, the only work on the control thread (no
lock, no clock, no encoding); a sender thread sorts them by :class:`Channel`, turns each
channel's rows into columns and sends them with ``send_columns`` in batches (every
``flush_rows`` rows or ``flush_seconds`` of wall time, so a viewer still sees the run live),
and everything still queued is sent when the recording closes. Each row is stamped with
the three timelines of :class:`Stamp`: simulated time, learning step and episode.
"""

from __future__ import annotations

import argparse
import collections
import importlib
import logging
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from runtime.recording.viewer import LOOPBACK, WebPorts, serve_web, supervise
from runtime.runs import run_folder

log = logging.getLogger(__name__)

APP_ID = "sspql"
"""Application id of every recording of this project (the viewer groups recordings by it)."""

RECORDING_FILE = "recording.rrd"
"""File name of a run's recording inside its output directory."""

SIM_TIME, STEP, EPISODE = "sim_time", "step", "episode"
"""The timelines: simulated time (s, from the message stamps), learning step, task episode."""

DEFAULT_VIEWER = "127.0.0.1:9876"
"""Where ``connect`` finds a viewer by default (``rerun`` listens there)."""

CONNECT_TIMEOUT_S = 0.5
"""How long :func:`init` waits for a viewer to accept a connection before giving up."""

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


# -- sinks --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sink:
    """A parsed sink: ``kind`` is a key of :data:`SINKS`; ``target`` its argument or ''."""

    kind: str
    target: str = ""


class SinkUnavailable(Exception):
    """The sink cannot be used here (unwritable file, no viewer); the text says why."""


def parse_sink(text: str) -> Sink:
    """Parse ``file[:PATH]``, ``connect[:ADDR]`` or ``off``; ValueError names a bad one."""
    kind, _, target = text.partition(":")
    if kind not in SINKS:
        raise ValueError(f"unknown Rerun sink {text!r}: use {', '.join(_SINK_FORMS)}")
    if kind == "off" and target:
        raise ValueError(f"Rerun sink 'off' takes no argument, got {text!r}")
    return Sink(kind, target)


def _file_sink(stream: Any, target: str, out_dir: Path | None, layout: Any) -> str:
    """Write to ``target`` or ``out_dir/recording.rrd``, checking first that it can be written."""
    if target:
        path = Path(target)
    elif out_dir is not None:
        path = out_dir / RECORDING_FILE
    else:
        raise ValueError("Rerun sink 'file' needs a path (file:PATH) or an output directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.open("wb").close()
    except OSError as error:
        raise SinkUnavailable(f"cannot write {path}: {error.strerror or error}") from error
    stream.save(path, default_blueprint=layout)
    return str(path)


def _connect_sink(stream: Any, target: str, out_dir: Path | None, layout: Any) -> str:
    """Stream to a viewer, after checking one accepts connections (rerun would block 5 s)."""
    url, host, port = viewer_url(target or DEFAULT_VIEWER)
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as error:
        raise SinkUnavailable(
            f"no Rerun viewer listens at {host}:{port} ({error}); start one with `rerun`"
        ) from error
    stream.connect_grpc(url, default_blueprint=layout)
    return url


SinkOpener = Callable[[Any, str, Path | None, Any], str]
"""Attaches a sink to a rerun stream: (stream, argument, output directory, blueprint) ->
a description of where the data goes."""

SINKS: dict[str, SinkOpener | None] = {
    "file": _file_sink,
    "connect": _connect_sink,
    "off": None,
}
"""Recording sinks by name (None: record nothing)."""

_SINK_FORMS = ("file[:PATH]", "connect[:HOST:PORT]", "off")


def viewer_url(address: str) -> tuple[str, str, int]:
    """The gRPC URL, host and port of a viewer given as URL, ``HOST:PORT`` or ``PORT``."""
    if "://" in address:
        rest = address.split("://", 1)[1].split("/", 1)[0]
        host, _, port_text = rest.rpartition(":")
        url = address
    else:
        host, _, port_text = address.rpartition(":")
        host = host or "127.0.0.1"
        url = ""
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"Rerun viewer address {address!r} needs a port (HOST:PORT)")
    port = int(port_text)
    return url or f"rerun+http://{host}:{port}/proxy", host, port


def new_recording_id() -> str:
    """A fresh recording id for a run (a UUIDv4, as rerun expects)."""
    return str(uuid.uuid4())


def init(
    app_id: str,
    recording_id: str,
    sink: str | Sink = "file",
    *,
    out_dir: str | Path | None = None,
    layout: bool = True,
) -> Recording:
    """Open this process's part of the run's recording.

    ``sink`` as in :func:`parse_sink`; a bare ``file`` writes ``out_dir/recording.rrd``.
    ``layout`` sends the project's default blueprint. Never raises for an unavailable rerun,
    an unwritable file or an absent viewer: it warns and returns a disabled recording.
    """
    parsed = parse_sink(sink) if isinstance(sink, str) else sink
    opener = SINKS[parsed.kind]
    if opener is None:
        return Recording()
    directory = Path(out_dir) if out_dir is not None else None
    try:
        sdk = _import_rerun()
        # rerun imports pyarrow.compute on its first tensor (0.1-0.3 s): at start-up, not
        # in the middle of a run
        importlib.import_module("pyarrow.compute")
    except ImportError as error:
        return _disabled(f"the rerun SDK cannot be imported ({error})")
    stream = sdk.RecordingStream(app_id, recording_id=recording_id)
    stream.set_log_tick_enabled(False)  # only our timelines: sim_time, step, episode
    stream.set_log_time_enabled(False)
    blueprint = _default_blueprint() if layout else None
    try:
        target = opener(stream, parsed.target, directory, blueprint)
    except SinkUnavailable as error:
        return _disabled(str(error))
    log.info("Rerun recording %s -> %s", recording_id, target)
    return Recording(stream, sdk, target=target)


def _import_rerun() -> Any:
    """The rerun SDK module (a function so tests can make it unavailable)."""
    return importlib.import_module("rerun")


def _default_blueprint() -> Any:
    from runtime.recording.blueprint import default_blueprint

    return default_blueprint()


def _disabled(reason: str) -> Recording:
    log.warning("Rerun recording is off: %s. Control goes on without it.", reason)
    return Recording()


# -- command-line flags shared by the nodes ----------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser, *, default: str = "off") -> None:
    """Add ``--rerun SINK`` and ``--recording-id ID`` to a node's or launcher's parser."""
    parser.add_argument(
        "--rerun",
        default=default,
        metavar="SINK",
        help=f"where to record: file[:PATH], connect[:HOST:PORT] (a running viewer) or off "
        f"(default: {default})",
    )
    parser.add_argument(
        "--recording-id",
        default=None,
        help="recording id shared by every process of the run (default: a new one)",
    )


def from_arguments(args: argparse.Namespace, *, out_dir: str | Path | None = None) -> Recording:
    """Open the recording the flags of :func:`add_arguments` ask for."""
    return init(APP_ID, args.recording_id or new_recording_id(), args.rerun, out_dir=out_dir)


# -- the recording of a launched multi-process run -----------------------------------------------


class RunRecording:
    """One recording for the processes of a launched run.

    :meth:`arguments` gives each process its flags: the shared recording id, and for a file
    sink its own part (``recording.<role>.rrd`` beside the target, which is
    ``out_dir/recording.rrd`` unless ``file:PATH`` names one); ``connect`` and ``off`` are
    passed on as they are. :meth:`finish`, once the processes have exited, merges the parts
    into the target.
    """

    def __init__(self, sink: str, out_dir: str | Path, recording_id: str | None = None) -> None:
        self.sink = parse_sink(sink)
        self.recording_id = recording_id or new_recording_id()
        self.target = Path(self.sink.target) if self.sink.target else Path(out_dir) / RECORDING_FILE
        self._parts: list[Path] = []

    def arguments(self, role: str) -> list[str]:
        """The ``--rerun`` and ``--recording-id`` flags of process ``role``."""
        if self.sink.kind != "file":
            sink = self.sink.kind + (f":{self.sink.target}" if self.sink.target else "")
            return ["--rerun", sink, "--recording-id", self.recording_id]
        part = self.target.with_name(f"{self.target.stem}.{role}.rrd")
        self._parts.append(part)
        return ["--rerun", f"file:{part}", "--recording-id", self.recording_id]

    def finish(self) -> Path | None:
        """Merge the parts into the target; the merged file, or None (nothing to merge, or
        merging failed: the parts stay, and ``sspql view`` opens them together)."""
        if self.sink.kind != "file" or not self._parts:
            return None
        return self.target if merge_parts(self._parts, self.target) else None


def rerun_cli() -> str | None:
    """Path of the ``rerun`` command-line tool shipped with the SDK, or None."""
    try:
        package = importlib.import_module("rerun_cli")
    except ImportError:
        return shutil.which("rerun")
    bundled = Path(str(package.__file__)).parent / "rerun"
    return str(bundled) if bundled.exists() else shutil.which("rerun")


def merge_parts(parts: Sequence[str | Path], out: str | Path) -> bool:
    """Join the parts of a run into ``out`` (``rerun rrd merge``) and delete them.

    Returns False (with a warning, parts kept: the viewer opens them together too) when the
    tool is missing or fails, or no part exists.
    """
    existing = [str(p) for p in parts if Path(p).is_file()]
    tool = rerun_cli()
    if not existing or tool is None:
        log.warning("Rerun: nothing merged into %s (parts %s, tool %s)", out, existing, tool)
        return False
    result = subprocess.run(
        [tool, "rrd", "merge", "-o", str(out), *existing],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        log.warning("Rerun: merging %s failed: %s", existing, result.stderr.strip()[-500:])
        return False
    for part in existing:
        Path(part).unlink()
    return True


# -- reading a recording back ------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EntityInfo:
    """What a recording holds for one entity: temporal rows, whether it has static data, and
    the timelines its temporal rows are on."""

    rows: int
    static: bool
    timelines: frozenset[str]


def summarise(path: str | Path) -> dict[str, EntityInfo]:
    """Every entity of the (first) recording in an ``.rrd`` file, by path (``/world/...``)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    static: dict[str, bool] = {}
    timelines: dict[str, set[str]] = {}
    for chunk in RrdReader(str(path)).stream():
        entity = chunk.entity_path
        rows.setdefault(entity, 0)
        static.setdefault(entity, False)
        timelines.setdefault(entity, set())
        if chunk.is_static:
            static[entity] = True
        else:
            rows[entity] += chunk.num_rows
            timelines[entity].update(chunk.timeline_names)
    return {e: EntityInfo(rows[e], static[e], frozenset(timelines[e])) for e in sorted(rows)}


def timeline_values(path: str | Path, entity: str, timeline: str) -> list[Any]:
    """The ``timeline`` value of every temporal row of ``entity`` (sequences as ints, times
    as ``timedelta``), in file order."""
    from rerun.chunk import RrdReader

    values: list[Any] = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            values += chunk.to_record_batch().column(timeline).to_pylist()
    return values


# -- sspql view ----------------------------------------------------------------------------------


def recording_files(path: str | Path) -> list[Path]:
    """The ``.rrd`` files of a run: ``DIR/recording.rrd``, else its unmerged parts
    (``DIR/recording.<role>.rrd``); a file as given."""
    target = Path(path)
    if target.is_file():
        return [target]
    merged = target / RECORDING_FILE
    if merged.is_file():
        return [merged]
    return sorted(target.glob("recording.*.rrd"))


def has_display() -> bool:
    """Whether a native viewer window can open here (Linux needs X11 or Wayland)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(files: Sequence[Path], *, web: WebPorts | None = None) -> list[str]:
    """The ``rerun`` command opening ``files``: natively, or as a web viewer on loopback."""
    tool = rerun_cli() or "rerun"
    command = [tool, *map(str, files)]
    if web is not None:
        command += ["--serve-web", "--bind", LOOPBACK, "--web-viewer-port", str(web.web),
                    "--port", str(web.grpc)]
    return command


def headless_help(files: Sequence[Path]) -> str:
    """What to do where no window can open."""
    names = " ".join(str(f) for f in files)
    return (
        "No display here (DISPLAY and WAYLAND_DISPLAY are unset), so no viewer window opens.\n"
        f"Recording: {names}\n"
        "  - copy it to a machine with a display and run: rerun " + " ".join(f.name for f in files)
        + "  (pip install 'rerun-sdk==0.41.*')\n"
        "  - or list what it holds: sspql view DIR --summary\n"
        "  - or serve a web viewer from here: sspql view DIR --web; it prints the link to open\n"
        "    and the two ports to forward (ssh -L PORT:127.0.0.1:PORT ...) from your machine"
    )


def web_help(ports: WebPorts) -> str:
    """What ``sspql view --web`` prints once the viewer listens: the link that opens the
    recording and how to reach it from another machine."""
    return (
        f"Rerun web viewer: open {ports.url}\n"
        f"  from another machine: ssh -L {ports.web}:{LOOPBACK}:{ports.web} "
        f"-L {ports.grpc}:{LOOPBACK}:{ports.grpc} THIS_HOST, then open the same link\n"
        "  Ctrl-C stops the viewer"
    )


def _port(text: str) -> int:
    """An argparse type: a TCP port, or 0 for a free one."""
    if not text.isdigit() or int(text) > 65535:
        raise argparse.ArgumentTypeError(f"not a port (0-65535): {text!r}")
    return int(text)


def view_main(argv: list[str]) -> int:
    """``sspql view DIR [--run N]``: open a run's recording in the Rerun viewer."""
    parser = argparse.ArgumentParser(prog="sspql view", description=view_main.__doc__)
    parser.add_argument(
        "path", help="an output directory (its latest run), a run's folder or an .rrd file"
    )
    parser.add_argument(
        "--run", type=int, metavar="N", default=None, help="open run N of DIR/runs/ instead"
    )
    parser.add_argument(
        "--web", type=_port, nargs="?", const=0, metavar="PORT", default=None,
        help="serve a web viewer on loopback, on PORT (default: a free one), and print its link",
    )
    parser.add_argument(
        "--summary", action="store_true", help="print the entities and timelines, open nothing"
    )
    args = parser.parse_args(argv)
    try:
        folder = run_folder(args.path, args.run)
    except ValueError as error:
        print(f"sspql view: {error}", file=sys.stderr)
        return 1
    files = recording_files(folder)
    if not files:
        print(f"sspql view: no Rerun recording in {folder}", file=sys.stderr)
        return 1
    if args.summary:
        for file in files:
            try:
                entities = summarise(file)
            except RuntimeError as error:  # rerun's reader: not an .rrd, or a damaged one
                print(f"sspql view: cannot read {file}: {error}", file=sys.stderr)
                return 1
            print(f"{file}:")
            for entity, info in entities.items():
                timelines = ", ".join(sorted(info.timelines)) or "-"
                kind = " + static" if info.static else ""
                print(f"  {entity}: {info.rows} rows on {timelines}{kind}")
        return 0
    if args.web is None and not has_display():
        print(headless_help(files))
        return 0
    with tempfile.TemporaryDirectory(prefix="sspql-view-") as scratch:
        opened = [*files, layout_file(Path(scratch))]
        if args.web is not None:
            return serve_web(lambda ports: viewer_command(opened, web=ports), args.web,
                             describe=web_help)
        return run_viewer(viewer_command(opened))


def layout_file(folder: Path) -> Path:
    """Today's default layout as a blueprint file in ``folder``, opened with the recording so
    a recording made before a layout change is shown with the current one too."""
    path = folder / "layout.rbl"
    _default_blueprint().save(APP_ID, path)
    return path


def run_viewer(command: list[str]) -> int:
    """Run the native viewer until it is closed or ``sspql view`` is stopped; its exit code."""
    return supervise(command)


# -- drawing helpers shared by the recorders -----------------------------------------------------


def planar(x: Any, y: Any, z: float = 0.0) -> np.ndarray:
    """(n, 3) float32 points at height ``z`` (m) from arrays of x and y (the views are 3D)."""
    x = np.asarray(x, dtype=np.float32)
    return np.stack([x, np.asarray(y, dtype=np.float32), np.full_like(x, z)], axis=-1)


def yaw_quaternions(theta: Any) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) of rotations by ``theta`` (rad) about +z."""
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1).astype(np.float32)


def circle(x: float, y: float, radius: float, points: int = 33) -> np.ndarray:
    """A closed polygon (points, 3) approximating a circle of ``radius`` (m) around (x, y)."""
    angles = np.linspace(0.0, 2.0 * np.pi, points)
    return planar(x + radius * np.cos(angles), y + radius * np.sin(angles))
