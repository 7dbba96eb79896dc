"""The command-line flags of recording shared by the nodes and launchers: ``--rerun SINK``
and ``--recording-id ID``; a node records through recorder processes of its own
(:mod:`runtime.recording.process`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from runtime.recording.names import APP_ID
from runtime.recording.process import RecordingSpec, RemoteRecording
from runtime.recording.sinks import new_recording_id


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


def from_arguments(
    args: argparse.Namespace, *, out_dir: str | Path | None = None
) -> RemoteRecording:
    """The node's recording the flags of :func:`add_arguments` ask for, drawn by recorder
    processes (each opens the sink when it starts)."""
    spec = RecordingSpec(APP_ID, args.recording_id or new_recording_id(), args.rerun,
                         None if out_dir is None else str(out_dir))
    return RemoteRecording(spec)
