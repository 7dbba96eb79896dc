"""``sspql export mcap DIR [--out FILE] [--follow]``: a run as ROS 2 messages in an MCAP file.

Reads the run log the controller wrote (``DIR/runlog.bin``, :mod:`controller.runlog`) and
writes ``DIR/run.mcap`` (:mod:`controller.ros2.convert` lists the topics), streaming: memory
stays flat in the run's length. ``--follow`` converts a log that is still being written,
as it grows, until the log's end row (its controller stopped) or SIGINT/SIGTERM (then the rows
written so far are converted and the file is closed properly); ``sspql sim --mcap`` runs this
beside the controller. A damaged or half-written log is exported as far as it is readable,
with one line saying what was left out.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from controller.ros2.convert import Counts, McapExporter
from controller.runlog import RUNLOG_FILE, End, ReadReport, RowReader, Tick
from runtime.commands import CommandTable, dispatch
from runtime.node import Shutdown
from runtime.runs import run_folder

MCAP_FILE = "run.mcap"
"""File name of a run's MCAP export inside its output directory."""

FOLLOW_POLL_S = 0.1
"""How often a followed log is looked at for new rows."""

PROGRESS_S = 5.0
"""Seconds between two progress lines."""


class ExportError(Exception):
    """The export cannot be done (no run log, unwritable output); the text says why."""


def find_runlog(path: str | Path, *, may_be_missing: bool = False) -> Path:
    """The run log of a run: ``path`` itself when it is a file, else the log in the run's
    folder ``path`` (an output folder of numbered runs: its latest run's; a followed run may
    not have written it yet: ``may_be_missing``). The one place that knows where a run keeps
    it."""
    target = Path(path)
    if target.is_file():
        return target
    if not may_be_missing and target.is_dir():
        target = run_folder(target)
    log = target / RUNLOG_FILE
    if may_be_missing:
        return log if target.is_dir() else target
    if not target.is_dir():
        raise ExportError(f"{target}: no such file or folder")
    if not log.is_file():
        raise ExportError(
            f"no run log in {target} (expected {log}, written by `sspql sim` or "
            "`sspql controller --runlog FILE`)")
    return log


def default_output(runlog: Path) -> Path:
    """Where the export of ``runlog`` goes by default: ``run.mcap`` beside it."""
    return runlog.with_name(MCAP_FILE)


@dataclass
class Export:
    """What an export did: its file, rows read, ticks and messages written, wall time (s),
    and what reading the log met."""

    out: Path
    rows: int
    ticks: int
    counts: Counts
    wall_s: float
    report: ReadReport
    stopped: bool = False
    """Stopped by a signal before the end of the log."""


def export_mcap(
    runlog: Path,
    out: Path,
    *,
    follow: bool = False,
    stop: Shutdown | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> Export:
    """Convert ``runlog`` into ``out``; a request on ``stop`` ends the export early, the file
    closed properly with what was converted. With ``follow``, wait for rows still to come
    (and for a log that does not exist yet) until the log's end row; there a stop request
    means "the writer is gone": the rest of the log is converted, then the file closed.
    ``progress`` gets (ticks so far, fraction of the log's bytes read) now and then."""
    started = time.monotonic()
    stop = stop or Shutdown()
    while follow and not runlog.exists() and not stop.requested:
        time.sleep(FOLLOW_POLL_S)
    try:
        reader = RowReader(runlog)
    except OSError as error:
        raise ExportError(f"cannot read {runlog}: {error.strerror or error}") from error
    try:
        output: IO[bytes] = out.open("wb")
    except OSError as error:
        reader.close()
        raise ExportError(f"cannot write {out}: {error.strerror or error}") from error
    ticks = 0
    shown = time.monotonic()
    with reader, output:
        exporter = McapExporter(output)
        ended = False
        try:
            while not ended:
                waiting = follow and not stop.requested
                for row in reader.rows(final=not waiting):
                    exporter.add(row)
                    ticks += isinstance(row, Tick)
                    ended = ended or isinstance(row, End)
                    if stop.requested and not follow:
                        break
                    if progress is not None and time.monotonic() - shown >= PROGRESS_S:
                        shown = time.monotonic()
                        progress(ticks, reader.position / max(runlog.stat().st_size, 1))
                if not waiting:
                    break
                if not ended:
                    time.sleep(FOLLOW_POLL_S)
        finally:
            exporter.finish()  # even when stopped: what was converted is a valid file
    report = reader.finish()
    return Export(out, report.rows, ticks, exporter.counts, time.monotonic() - started, report,
                  stopped=stop.requested and not follow)


def mcap_main(argv: list[str]) -> int:
    """``sspql export mcap DIR [--out FILE] [--follow]``."""
    parser = argparse.ArgumentParser(prog="sspql export mcap", description=__doc__.split("\n")[0])
    parser.add_argument("run", help=f"a run's folder (holding {RUNLOG_FILE}) or a run log file")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"the MCAP file to write (default: {MCAP_FILE} beside the log)")
    parser.add_argument("--follow", action="store_true",
                        help="convert a log still being written, until its controller stops")
    args = parser.parse_args(argv)
    prog = "sspql export mcap"
    try:
        runlog = find_runlog(args.run, may_be_missing=args.follow)
        out = args.out or default_output(runlog)
        shutdown = Shutdown()
        with shutdown.handling_signals():
            result = export_mcap(runlog, out, follow=args.follow, stop=shutdown,
                                 progress=_progress(prog))
    except ExportError as error:
        print(f"{prog}: {error}", file=sys.stderr)
        return 1
    if result.rows == 0:
        out.unlink(missing_ok=True)
        print(f"{prog}: {runlog}: no readable rows (not a run log, or empty)", file=sys.stderr)
        return 1
    problem = result.report.problem()
    if result.stopped:
        print(f"{prog}: stopped; {out} holds the run up to where it got", file=sys.stderr)
    elif problem:
        print(f"{prog}: {runlog}: {problem}; everything readable was exported", file=sys.stderr)
    counts = result.counts
    print(f"wrote {out}: {result.ticks:,} ticks, {counts.total:,} messages on "
          f"{len(counts.messages)} topics in {result.wall_s:.1f} s")
    return 0


def _progress(prog: str) -> Callable[[int, float], None]:
    def show(ticks: int, fraction: float) -> None:
        print(f"{prog}: {ticks:,} ticks ({100 * fraction:.0f}% of the log)", file=sys.stderr,
              flush=True)

    return show


EXPORTS: CommandTable = {
    "mcap": ("controller.ros2.export:mcap_main", "a run as ROS 2 messages in an MCAP file"),
}


def main(argv: list[str]) -> int:
    """``sspql export <format> ...``."""
    return dispatch("sspql export", EXPORTS, argv)
