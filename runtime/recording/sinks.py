"""Where a process's part of a run's recording goes: its sink, opened by :func:`init`.

One run is one recording: every process calls :func:`init` with the same application id and
recording id (the launcher makes one with :func:`new_recording_id` and hands it to each
process), so the viewer shows them as one recording. The sink says where the data goes:

- ``file[:PATH]``: an ``.rrd`` file, by default ``DIR/recording.rrd`` in the run's output
  directory. Two processes cannot write one ``.rrd`` (each writes its own stream header and
  footer; tried: the result does not decode), so under the launcher each process writes its
  part ``DIR/recording.<role>.rrd`` and the launcher joins the parts into
  ``DIR/recording.rrd`` (``rerun rrd merge``) when the run ends
  (:class:`runtime.recording.parts.RunRecording`).
- ``connect[:ADDR]``: stream to a running viewer (``HOST:PORT``, ``PORT`` or a
  ``rerun+http://HOST:PORT/proxy`` URL; default ``127.0.0.1:9876``).
- ``off``: nothing is recorded.

Recording must never stop control: when rerun cannot be imported, the output file cannot be
written or no viewer listens (rerun's own connect blocks for 5 s), :func:`init` logs one
warning and returns a disabled :class:`Recording` whose methods do nothing.
"""

from __future__ import annotations

import importlib
import logging
import socket
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from runtime.recording.names import RECORDING_FILE
from runtime.recording.stream import Recording

log = logging.getLogger(__name__)

DEFAULT_VIEWER = "127.0.0.1:9876"
"""Where ``connect`` finds a viewer by default (``rerun`` listens there)."""

CONNECT_TIMEOUT_S = 0.5
"""How long :func:`init` waits for a viewer to accept a connection before giving up."""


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
