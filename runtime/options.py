"""Checks of command-line options before any work: output folders, ports, counts.

Every subcommand that writes somewhere or listens somewhere calls these on its options first,
so that a bad path or port ends the command at once with one line naming the option (exit
code :data:`USAGE_ERROR`), not with a traceback after minutes of work. A folder is checked by
doing what the work will do: creating it and a file in it (permission bits alone say nothing
to root, and a read-only mount or a file in the way is found only by trying).
"""

from __future__ import annotations

import socket
import sys
import tempfile
from pathlib import Path

from runtime.validation import check_range

USAGE_ERROR = 2
"""Exit code of a command refused for its options (as argparse's own errors)."""


def writable_dir(option: str, path: str | Path) -> Path:
    """Create the folder ``path`` (and its parents) unless it exists, and create and delete a
    file in it; returns it. ``ValueError`` naming ``option`` when a file is in the way or the
    folder cannot be created or written."""
    folder = Path(path)
    problem = _unwritable(folder, folder)
    if problem is not None:
        raise ValueError(f"{option} {folder}: {problem}")
    return folder


def writable_parent(option: str, path: str | Path) -> Path:
    """:func:`writable_dir` for the folder a file ``path`` is to be written into."""
    target = Path(path)
    problem = _unwritable(target.parent, target)
    if problem is not None:
        raise ValueError(f"{option} {target}: {problem}")
    return target


def _unwritable(folder: Path, shown: Path) -> str | None:
    """Why ``folder`` cannot be made and written (the text follows ``shown``, the path the
    user gave), or None: then it exists."""
    blocker = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        return f"{'' if blocker == shown else f'{blocker} '}is a file, not a folder"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-check-"):
            pass
    except OSError as error:
        return f"cannot write in {folder} ({error.strerror or error})"
    return None


def check_port(option: str, value: int, *, free: bool = False) -> int:
    """``value`` as a TCP port: 1..65535, or also 0 (pick a free one) when ``free``."""
    check_range(option, value, 0 if free else 1, 65535)
    return value


def check_bindable(option: str, value: int, host: str = "127.0.0.1") -> None:
    """``ValueError`` naming ``option`` unless TCP port ``value`` on ``host`` can be listened
    on right now (nothing else holds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, value))
        except OSError as error:
            raise ValueError(
                f"{option} {value}: cannot listen on {host}:{value} ({error.strerror or error})"
            ) from None


def check_at_least(option: str, value: float, low: float) -> None:
    """``ValueError`` naming ``option`` unless ``value >= low``."""
    if not value >= low:
        raise ValueError(f"{option} must be >= {low:g}, got {value:g}")


def refuse(prog: str, error: ValueError) -> int:
    """Print ``prog: error: <error>`` (one line) on stderr; returns :data:`USAGE_ERROR`."""
    print(f"{prog}: error: {error}", file=sys.stderr)
    return USAGE_ERROR
