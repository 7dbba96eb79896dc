"""``sspql bench <name>``: benchmarks that reproduce the paper and measure the service."""

from __future__ import annotations

from runtime.commands import CommandTable, dispatch

BENCHMARKS: CommandTable = {
    "paper": ("bench.paper:main", "Figs. 9-11: SSPQL vs Q-learning on approach a/b and turn"),
    "results-diff": ("bench.results_diff:main", "two bench paper results.json: same results?"),
    "compare": ("bench.compare:main", "every learner on any Discrete Gymnasium env"),
    "planning": ("bench.planning:main", "replan time at 1e3..1e6 states vs bare Dijkstra"),
    "latency": ("bench.latency:main", "Zenoh round trip and control-loop latency"),
    "drivers": ("bench.drivers:main", "CAN command-to-wire, sonar scan rate, camera time"),
    "journal": ("bench.journal:main", "journal cost per transition, restart-to-resume time"),
    "recording": ("bench.recording_overhead:main", "Rerun logging overhead and .rrd size"),
    "mcap": ("bench.mcap:main", "ROS 2 export: .mcap size and export time per 1000 ticks"),
    "calibrate": ("bench.calibrate:main", "the simulated base's odometry calibration (UMBmark)"),
    "world": ("bench.world:main", "simulator ticks/s and sonar/camera readings/s"),
    "faults": ("bench.faults:main", "fault injection: controller kills, damaged state"),
    "fault-nodes": ("bench.fault_nodes:main", "pauses, kills, unplugs, garbage into every node"),
    "fleet": ("bench.fleet:main", "robots sharing vs alone: episodes to learn, bytes, rates"),
    "viewer": ("bench.viewer:main", "screenshots of sspql view --web in headless Chromium"),
}


def main(argv: list[str]) -> int:
    """Run one benchmark by name."""
    return dispatch("sspql bench", BENCHMARKS, argv)
