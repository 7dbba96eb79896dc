"""``sspql bench mcap``: what the ROS 2 export of a run costs, next to its Rerun recording.

For each run length of ``--ticks`` (in-process lockstep runs,
:func:`bench.recording_overhead.lockstep_run`, the scene reset every ``--episode-ticks``), one run
records to ``.rrd`` and to the run log at once; then ``sspql export mcap`` converts the log in
a process of its own. Reported per 1,000
ticks: the ``.mcap``, run log and ``.rrd`` sizes and the export's wall time (its own count,
without the interpreter's start-up); and, per length, the exporter's peak resident memory
(``wait4``), which stays flat when the export streams, and its CPU time; the CPU time per
1,000 ticks is the difference between the longest and the shortest run's (the interpreter's
start-up cancels out), a figure that load on the machine barely moves, unlike wall time.
Also the run log's cost to the loop: the same seeded run with recording off and with the run
log alone, alternated ``--rounds`` times (median ticks per second). Results go to ``DIR/mcap.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.recording_overhead import lockstep_run
from controller.ros2.export import MCAP_FILE
from controller.runlog import RUNLOG_FILE, RunLogWriter
from runtime.recording.names import APP_ID, RECORDING_FILE
from runtime.recording.sinks import init, new_recording_id

_WROTE = re.compile(r"wrote .*: ([\d,]+) ticks, ([\d,]+) messages on (\d+) topics in ([\d.]+) s")


@dataclass
class Length:
    """One run length: sizes (bytes), messages, export wall time (s), the exporting
    process's CPU time (s) and peak memory (KiB)."""

    ticks: int
    mcap_bytes: int
    runlog_bytes: int
    rrd_bytes: int
    messages: int
    export_s: float
    export_cpu_s: float
    export_peak_rss_kib: int

    def per_1000(self, value: float) -> float:
        return value * 1000 / self.ticks


@dataclass
class Result:
    """Every length, the figures per 1,000 ticks of the longest, and the run log's cost."""

    lengths: list[Length]
    mcap_kib_per_1000_ticks: float
    runlog_kib_per_1000_ticks: float
    rrd_kib_per_1000_ticks: float
    export_s_per_1000_ticks: float
    export_cpu_s_per_1000_ticks: float
    off_ticks_per_s: float
    runlog_ticks_per_s: float
    runlog_slowdown: float


def export_process(directory: Path) -> tuple[int, float, float, int]:
    """``sspql export mcap DIR`` in its own process: messages, its export time (s), the
    process's CPU time (s) and peak resident memory (KiB, from ``wait4``)."""
    log = directory / "export.out"
    with log.open("w") as out:
        child = subprocess.Popen(  # noqa: S603 - our own entry point
            [sys.executable, "-m", "sspql.cli", "export", "mcap", str(directory)],
            stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait
    text = log.read_text()
    match = _WROTE.search(text)
    if child.returncode != 0 or match is None:
        raise RuntimeError(f"sspql export mcap {directory} failed: {text.strip()[-500:]}")
    return (int(match[2].replace(",", "")), float(match[4]), usage.ru_utime + usage.ru_stime,
            usage.ru_maxrss)


def measure_length(directory: Path, ticks: int, episode_ticks: int, seed: int) -> Length:
    """One run of ``ticks`` recording to both, then its export."""
    directory.mkdir(parents=True, exist_ok=True)
    rec = init(APP_ID, new_recording_id(), "file", out_dir=directory)
    with RunLogWriter(directory / RUNLOG_FILE) as writer:
        lockstep_run(rec, ticks=ticks, episode_ticks=episode_ticks, seed=seed, runlog=writer)
    messages, export_s, cpu_s, peak = export_process(directory)
    return Length(ticks, (directory / MCAP_FILE).stat().st_size,
                  (directory / RUNLOG_FILE).stat().st_size,
                  (directory / RECORDING_FILE).stat().st_size, messages, export_s, cpu_s, peak)


def loop_cost(directory: Path, *, rounds: int, ticks: int, episode_ticks: int, seed: int
              ) -> tuple[float, float]:
    """Median ticks per second of the lockstep loop with nothing recorded and with the run
    log alone (Rerun off), alternated."""
    rates: dict[bool, list[float]] = {False: [], True: []}
    for index in range(rounds):
        for logged in (False, True):
            rec = init(APP_ID, new_recording_id(), "off")
            if logged:
                with RunLogWriter(directory / f"cost{index}.bin") as writer:
                    run = lockstep_run(rec, ticks=ticks, episode_ticks=episode_ticks, seed=seed,
                                       runlog=writer)
            else:
                run = lockstep_run(rec, ticks=ticks, episode_ticks=episode_ticks, seed=seed)
            rates[logged].append(ticks / run.wall_s)
    return statistics.median(rates[False]), statistics.median(rates[True])


def main(argv: list[str]) -> int:
    """Print the figures and write ``DIR/mcap.json``."""
    parser = argparse.ArgumentParser(prog="sspql bench mcap", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--ticks", default="2000,8000", help="run lengths (ticks), a,b,...")
    parser.add_argument("--episode-ticks", type=int, default=1000, help="ticks per scene")
    parser.add_argument("--rounds", type=int, default=3, help="loop-cost runs, each way")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        lengths = sorted({int(t) for t in args.ticks.split(",")})
    except ValueError:
        parser.error(f"--ticks must be integers separated by commas, got {args.ticks!r}")
    if min(lengths) < 1 or args.episode_ticks < 1 or args.rounds < 1:
        parser.error("--ticks, --episode-ticks and --rounds must be >= 1")
    done = []
    for ticks in lengths:
        done.append(measure_length(args.out / f"run{ticks}", ticks, args.episode_ticks,
                                   args.seed))
        print(f"{ticks:,} ticks: exported in {done[-1].export_s:.1f} s, peak memory "
              f"{done[-1].export_peak_rss_kib / 1024:,.0f} MiB", file=sys.stderr)
    off, logged = loop_cost(args.out, rounds=args.rounds, ticks=lengths[0],
                            episode_ticks=args.episode_ticks, seed=args.seed)
    shortest, longest = done[0], done[-1]
    extra_ticks = longest.ticks - shortest.ticks
    cpu = (1000 * (longest.export_cpu_s - shortest.export_cpu_s) / extra_ticks if extra_ticks
           else longest.per_1000(longest.export_cpu_s))
    result = Result(
        done, longest.per_1000(longest.mcap_bytes) / 1024,
        longest.per_1000(longest.runlog_bytes) / 1024,
        longest.per_1000(longest.rrd_bytes) / 1024, longest.per_1000(longest.export_s), cpu,
        off, logged, 1.0 - logged / off)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mcap.json").write_text(json.dumps(asdict(result), indent=2) + "\n")
    print(f"per 1,000 ticks ({longest.ticks:,}-tick run, {longest.messages:,} messages):")
    print(f"  .mcap {result.mcap_kib_per_1000_ticks:,.0f} KiB, run log "
          f"{result.runlog_kib_per_1000_ticks:,.0f} KiB, .rrd {result.rrd_kib_per_1000_ticks:,.0f}"
          f" KiB; export {result.export_s_per_1000_ticks:.2f} s wall, "
          f"{result.export_cpu_s_per_1000_ticks:.2f} s CPU")
    print("  exporter peak memory: " + ", ".join(
        f"{d.export_peak_rss_kib / 1024:,.0f} MiB at {d.ticks:,} ticks" for d in done))
    print(f"  run log's cost to the loop: {off:,.0f} -> {logged:,.0f} ticks/s "
          f"({100 * result.runlog_slowdown:.1f}% slower, median of {args.rounds})")
    return 0
