"""``sspql <subcommand> [args]``: dispatch to the module that owns each process or job.

Each subcommand names a ``module:function`` taking the remaining arguments and returning an
exit code. Modules are imported only when their subcommand runs, so ``sspql driver can-base``
on the robot never imports the simulator, and a broken optional dependency affects only the
subcommands that use it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "inprocess": ("sim.inprocess:main", "run the whole task in one process (no Zenoh)"),
    "sim": ("sim.launch:main", "start controller and simulated base as processes, run episodes"),
    "controller": ("controller.node:main", "the controller node (perception, task, learner)"),
    "sim-base": ("sim.base_node:main", "the loopback simulated base node"),
    "driver": ("drivers.cli:main", "a hardware driver node: can-base, sonar, camera"),
    "emulator": ("sim.emulators.cli:main", "wire-level hardware emulators for HIL runs"),
    "bench": ("bench.cli:main", "benchmarks: paper, compare, planning, latency, drivers, ..."),
    "config": ("interfaces.config:main", "check a deployment configuration file"),
    "state": ("controller.durable.cli:main", "show, export or reset the learned state"),
    "view": ("interfaces.recording:view_main", "open a run's Rerun recording"),
}


def _usage() -> str:
    lines = ["usage: sspql <subcommand> [args]", "", "subcommands:"]
    lines += [f"  {name:<11} {text}" for name, (_, text) in SUBCOMMANDS.items()]
    return "\n".join(lines)


def _resolve(target: str) -> Callable[[list[str]], int]:
    module_name, function_name = target.split(":")
    function: Callable[[list[str]], int] = getattr(
        importlib.import_module(module_name), function_name
    )
    return function


def main(argv: Sequence[str] | None = None) -> int:
    """Run the subcommand named by the first argument; ``-h`` lists them."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"sspql: unknown subcommand {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    return _resolve(SUBCOMMANDS[name][0])(rest)


if __name__ == "__main__":
    sys.exit(main())
