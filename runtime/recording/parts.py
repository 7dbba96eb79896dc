"""The recording of a launched multi-process run: one part per process, merged when the run
ends (two processes cannot write one ``.rrd``), and the ``rerun`` tool that merges them."""

from __future__ import annotations

import importlib
import logging
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

from runtime.recording.names import RECORDING_FILE
from runtime.recording.sinks import new_recording_id, parse_sink

log = logging.getLogger(__name__)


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
