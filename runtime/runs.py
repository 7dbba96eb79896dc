"""Numbered run folders (every run into one ``--out`` keeps its own records) and the records
written into them as a run goes.

``sspql sim`` and ``sspql inprocess`` write each run's records (``summary.json``,
``episodes.jsonl``, ``recording.rrd``, the nodes' logs) into a new folder
``OUT/runs/001``, ``OUT/runs/002``, ...; what the runs share (the learned state,
``OUT/state``) stays beside them. A second run into the same ``--out`` thus resumes learning
without replacing the record of the first. ``sspql view OUT`` opens the latest run,
``--run N`` another.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

RUNS = "runs"
"""Name of the folder of numbered runs inside an output folder."""

DIGITS = 3
"""Run numbers are zero-padded to this many digits (001); more runs simply get more."""


def runs(out: str | Path) -> list[tuple[int, Path]]:
    """The numbered run folders of ``out``, oldest first, with their numbers."""
    folder = Path(out) / RUNS
    if not folder.is_dir():
        return []
    found = [(int(p.name), p) for p in folder.iterdir() if p.name.isdigit() and p.is_dir()]
    return sorted(found)


def new_run(out: str | Path) -> Path:
    """Create and return the next run folder of ``out`` (``out/runs/NNN``). Two runs starting
    at once get different folders (creating one fails for the second, which takes the next)."""
    existing = runs(out)
    number = existing[-1][0] + 1 if existing else 1
    while True:
        folder = Path(out) / RUNS / f"{number:0{DIGITS}d}"
        try:
            folder.mkdir(parents=True)
        except FileExistsError:
            number += 1
            continue
        return folder


def run_folder(out: str | Path, number: int | None = None) -> Path:
    """Run ``number`` of ``out`` (None: the latest); ``out`` itself when it holds no numbered
    runs and no number is asked for (a single run's folder, or a layout from before runs).
    ``ValueError`` when the asked run does not exist."""
    existing = dict(runs(out))
    if number is None:
        return existing[max(existing)] if existing else Path(out)
    if number not in existing:
        known = ", ".join(str(n) for n in sorted(existing)) or "none"
        raise ValueError(f"no run {number} in {out} (runs: {known})")
    return existing[number]


def write_atomically(path: str | Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` at once (write a partial file, then rename it): a crash
    leaves the old file or the new one, never half of one."""
    target = Path(path)
    partial = target.with_name(target.name + ".partial")
    partial.write_bytes(data)
    partial.replace(target)


def append_record(path: str | Path, record: Any) -> None:
    """Append ``record`` as one JSON line to ``path``; the file is closed (its line handed to
    the system) when this returns, so a crash of the process after it loses nothing."""
    with Path(path).open("a") as out:
        out.write(json.dumps(record) + "\n")


def count_records(path: str | Path) -> int:
    """How many complete lines :func:`append_record` wrote to ``path`` (0 if it is missing)."""
    target = Path(path)
    return target.read_bytes().count(b"\n") if target.exists() else 0
