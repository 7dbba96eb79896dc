"""``sspql <subcommand> [args]``: the one console command, a subcommand per process and job."""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Sequence

from runtime.commands import CommandTable, dispatch

SUBCOMMANDS: CommandTable = {
    "inprocess": ("sim.inprocess:main", "run the whole task in one process (no Zenoh)"),
    "sim": ("sim.launch:main", "start controller and simulated base as processes, run episodes"),
    "fleet": ("sim.fleet:main", "N robots that learn together: controllers share transitions"),
    "controller": ("sspql.nodes:controller_main", "the controller: perception, task, learners"),
    "sim-base": ("sspql.nodes:sim_base_main", "the loopback simulated base node"),
    "driver": ("sspql.nodes:driver_main", "a hardware driver node: can-base, sonar, camera"),
    "emulator": ("sspql.nodes:emulator_main", "wire-level hardware emulators for HIL runs"),
    "bench": ("bench.cli:main", "benchmarks that reproduce the paper and measure the service"),
    "config": ("sspql.config:main", "check a deployment configuration file"),
    "state": ("controller.durable.cli:main", "show, export or reset the learned state"),
    "view": ("runtime.recording.view:main", "open a run's Rerun recording"),
    "export": ("controller.ros2.export:main", "export a run: mcap (ROS 2 messages)"),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sspql`` console script.

    A reader that stops reading (``sspql view DIR --summary | head``) ends the output quietly,
    as SIGPIPE ends other commands: exit 141 (128 + SIGPIPE), no traceback."""
    try:
        code = dispatch("sspql", SUBCOMMANDS, argv)
        sys.stdout.flush()  # a closed pipe shows here, not at exit where it cannot be caught
    except BrokenPipeError:
        # later writes (the interpreter's flush at exit) go nowhere instead of failing again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    return code


if __name__ == "__main__":
    sys.exit(main())
