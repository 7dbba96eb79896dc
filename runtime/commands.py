"""Subcommand dispatch shared by ``sspql`` and its command groups (bench, driver, emulator).

A table maps each subcommand to ``"module:function"`` plus a one-line help. The module is
imported only when its subcommand runs, so a driver on the robot never imports the
simulator, and a broken optional dependency affects only the subcommands that use it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping, Sequence

CommandTable = Mapping[str, tuple[str, str]]
"""Subcommand name -> (``"module:function"``, one-line help)."""


def usage(prog: str, table: CommandTable) -> str:
    """The help text listing every subcommand of ``prog``."""
    width = max(len(name) for name in table) + 2
    lines = [f"usage: {prog} <subcommand> [args]", "", "subcommands:"]
    lines += [f"  {name:<{width}}{text}" for name, (_, text) in table.items()]
    return "\n".join(lines)


def resolve(target: str) -> Callable[[list[str]], int]:
    """Import ``"module:function"`` and return the function."""
    module_name, function_name = target.split(":")
    function: Callable[[list[str]], int] = getattr(
        importlib.import_module(module_name), function_name
    )
    return function


Call = Callable[[str, Callable[..., int], list[str]], int]
"""How a subcommand's function is run: ``call(name, function, arguments)``."""


def dispatch(
    prog: str, table: CommandTable, argv: Sequence[str] | None = None, *, call: Call | None = None
) -> int:
    """Run the subcommand named by the first argument; ``-h`` lists them. Returns an exit code.
    ``call`` runs the subcommand's function (default: with its arguments), e.g. with a base
    setup from a deployment file (:mod:`sspql.nodes`)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage(prog, table))
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in table:
        print(f"{prog}: unknown subcommand {name!r}\n\n{usage(prog, table)}", file=sys.stderr)
        return 2
    function = resolve(table[name][0])
    return function(rest) if call is None else call(name, function, rest)
