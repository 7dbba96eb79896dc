"""``sspql bench faults --out DIR [--quick] [--only NAMES]``: fault injection, as numbers.

A list of named sections (:data:`SECTIONS`), each a module with ``run(scratch, quick, rng)``
returning its results and ``table(results)`` printing them; a new kind of fault is a new
section. Now:

- ``kills``: SIGKILL of the controller at random moments against the simulated base, with
  the transitions lost or doubled (must be 0), see :mod:`bench.faults_kill`;
- ``damage``: damaged journals and snapshots of every kind and what a restart restored, see
  :mod:`bench.faults_damage`.

``--quick`` runs a few faults of each (a test runs it); the full run does >= 50 kills.
Results go to ``DIR/faults.json`` (written after each section, so an interrupted run keeps
the finished ones) and are printed as tables. Seeded (``--seed``): the kill moments and the
damage are drawn from it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

RunSection = Callable[[Path, bool, np.random.Generator], dict[str, Any]]
"""A section's ``run(scratch, quick, rng)``: its results (JSON-serialisable)."""

TableSection = Callable[[dict[str, Any]], str]
"""A section's ``table(results)``: readable lines."""


@dataclass(frozen=True)
class Section:
    """One kind of fault: its name, what it shows, and the module that runs and prints it."""

    name: str
    title: str
    module: str

    def functions(self) -> tuple[RunSection, TableSection]:
        """The section's ``run`` and ``table``."""
        module = importlib.import_module(self.module)
        run: RunSection = module.run
        table: TableSection = module.table
        return run, table


SECTIONS: list[Section] = [
    Section("kills", "SIGKILL of the controller at random moments", "bench.faults_kill"),
    Section("damage", "damaged journals and snapshots of every kind", "bench.faults_damage"),
]
"""Every section, in the order they run."""


def main(argv: list[str]) -> int:
    """``sspql bench faults --out DIR [--quick] [--only kills,damage] [--seed N]``."""
    parser = argparse.ArgumentParser(prog="sspql bench faults", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="results directory")
    parser.add_argument("--quick", action="store_true", help="a few faults of each section")
    parser.add_argument("--only", default="", help="comma-separated sections (default: all)")
    parser.add_argument("--seed", type=int, default=13, help="seed of kill moments and damage")
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(",") if n] or [s.name for s in SECTIONS]
    unknown = sorted(set(names) - {s.name for s in SECTIONS})
    if unknown:
        parser.error(f"unknown section(s) {', '.join(unknown)}; "
                     f"choose from {', '.join(s.name for s in SECTIONS)}")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        parser.error(f"--out {args.out}: {error.strerror or error}")
    rng = np.random.default_rng(args.seed)
    results: dict[str, Any] = {"quick": args.quick, "seed": args.seed}
    for section in (s for s in SECTIONS if s.name in names):
        run, table = section.functions()
        print(f"== {section.name}: {section.title}", file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory(dir=args.out, prefix=f"faults-{section.name}-") as scratch:
            results[section.name] = run(Path(scratch), args.quick, rng)
        (args.out / "faults.json").write_text(json.dumps(results, indent=1) + "\n")
        print(table(results[section.name]), flush=True)
    print(f"written {args.out / 'faults.json'}")
    return 0
