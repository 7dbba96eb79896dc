"""``sspql bench results-diff A B``: whether two ``results.json`` of ``sspql bench paper`` hold
the same results, timings aside.

A speed-up of the simulator or of the bench's execution must change no result: the same seeds
give the same steps, successes, optimal policies and statistics, to the bit. This compares two
results files value by value (floats exactly, no tolerance) except the keys that measure time
(:data:`TIMINGS`), and names the first paths that differ. Exit status 0 when they agree, 1 when
they differ, 2 for a file that cannot be read.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from runtime.options import refuse

TIMINGS = frozenset({"learning_seconds", "total_seconds", "steps_per_cpu_second"})
"""Keys whose values are wall or CPU time: they differ between any two runs."""


def differences(a: Any, b: Any, path: str = "$") -> list[str]:
    """The paths (``$.turn.sspql[3]``) where ``a`` and ``b`` differ, keys in :data:`TIMINGS`
    skipped; floats compare exactly (``json`` reads back the numbers it wrote)."""
    if isinstance(a, dict) and isinstance(b, dict):
        found = []
        for key in sorted(set(a) | set(b)):
            if key in TIMINGS:
                continue
            if key not in a or key not in b:
                found.append(f"{path}.{key}: only in {'B' if key not in a else 'A'}")
            else:
                found += differences(a[key], b[key], f"{path}.{key}")
        return found
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items against {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in
                differences(x, y, f"{path}[{i}]")]
    if type(a) is not type(b) or a != b:
        if a != a and b != b:  # NaN in both (e.g. an interval of one seed)
            return []
        return [f"{path}: {a!r} against {b!r}"]
    return []


def main(argv: list[str]) -> int:
    """``sspql bench results-diff A B``."""
    parser = argparse.ArgumentParser(
        prog="sspql bench results-diff", description=__doc__.split("\n")[0]
    )
    parser.add_argument("a", type=Path, help="a results.json (or the folder holding it)")
    parser.add_argument("b", type=Path, help="another results.json (or its folder)")
    parser.add_argument("--show", type=int, default=10, help="differences listed at most")
    args = parser.parse_args(argv)
    loaded = []
    for path in (args.a, args.b):
        file = path / "results.json" if path.is_dir() else path
        try:
            loaded.append(json.loads(file.read_text()))
        except (OSError, ValueError) as error:
            return refuse(parser.prog, ValueError(f"{file}: {error}"))
    found = differences(*loaded)
    if not found:
        print(f"same results (timings aside): {args.a} and {args.b}")
        return 0
    print(f"{len(found)} differences between {args.a} (A) and {args.b} (B):")
    for line in found[: args.show]:
        print(f"  {line}")
    return 1
