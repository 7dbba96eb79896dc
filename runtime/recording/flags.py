"""The command-line flags of recording shared by the nodes and launchers: ``--rerun SINK``
and ``--recording-id ID``."""

from __future__ import annotations

import argparse
from pathlib import Path

from runtime.recording.names import APP_ID
from runtime.recording.sinks import init, new_recording_id
from runtime.recording.stream import Recording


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
