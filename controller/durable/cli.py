"""``sspql state show|export|reset DIR``: look at, export or erase the learned state.

``DIR`` is the deployment's ``state.dir`` (one learner directory per learned sub-task) or one
learner directory. ``show`` and ``export`` only read: they restore each learner in memory
(snapshot + journal replay), may run while the controller runs, work on a read-only copy and
create no file in ``DIR`` (not even SQLite's ``-wal``/``-shm``). ``show`` reports each part:
a missing sub-task, a damaged journal (and what a restore keeps), a damaged snapshot, the
episode counter; it exits 1 when any part is missing or damaged. ``reset`` deletes the journal
and snapshots (only those files) and asks for ``--yes``; it is refused while a controller
holds the directory.

``export --out OUT`` writes, per learner, ``OUT/<name>.npz`` (the learner's own arrays: Q,
goals, model keys and counts, plan; plus the greedy policy and the model decoded into
``model_state``, ``model_action``, ``model_next_state``, ``model_count``,
``model_probability``) and ``OUT/<name>.json`` (spec, progress, Q, policy, the model's
transitions with counts and probabilities, and the plan; infinite costs as null).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from controller.durable.journal import JournalError
from controller.durable.lock import DirectoryLock
from controller.durable.snapshot import SnapshotError, SnapshotStore, decode
from controller.durable.store import (
    JOURNAL_NAME,
    Restored,
    StateError,
    learner_dirs,
    open_read_only,
)
from controller.fleet.ledger import LEDGER_NAME
from controller.learners import COUNTER_NAME, LEARNED_SUBTASKS, read_counter
from controller.learning import Agent, TransitionModel
from runtime.options import refuse, writable_dir


def show(directory: Path) -> tuple[str, bool]:
    """A report of one learner directory: spec, progress, the journal's and each snapshot's
    health, what was learned; and whether every part is whole. Reads only: a damaged journal
    is reported with what a restore keeps (rebuilt in a temporary directory)."""
    snapshots = [_snapshot_line(path) for path in SnapshotStore(directory).paths()]
    whole = all("DAMAGED" not in line for line in snapshots)
    try:
        restored = open_read_only(directory)
    except (StateError, JournalError, ValueError) as error:
        return "\n".join([f"{directory}: CANNOT BE RESTORED ({error})", *snapshots]), False
    spec, progress, report = restored.spec, restored.progress, restored.report
    agent = restored.agent
    lines = [
        f"{directory}: learner {spec.name!r}, {spec.n_states} states x {spec.n_actions} "
        f"actions, seed {spec.seed}",
    ]
    if report.repair is not None:
        whole = False
        lines.append(f"  journal: DAMAGED: {report.repair.describe()}; the controller will set "
                     "it aside and go on from there")
    lost = sum(last - first + 1 for first, last in restored.lost)
    lines.append(
        f"  journal: {progress.seq} rows, {progress.steps} steps, {progress.episodes} episodes"
        + (f", episode open ({progress.episode_steps} steps)" if progress.episode_steps else "")
        + (f", {lost} rows lost to earlier damage" if lost else "")
    )
    lines += snapshots or ["  snapshots: none (a restore replays the whole journal)"]
    lines.append(
        f"  restored from {report.snapshot.name if report.snapshot else 'the journal alone'}"
        f" + {report.replayed} rows in {report.seconds * 1e3:.1f} ms"
    )
    visited = int(np.count_nonzero(np.any(agent.q != 0.0, axis=1)))
    lines.append(f"  Q: {visited}/{spec.n_states} states with a nonzero value, max "
                 f"{float(agent.q.max()):.4g}")
    model = _model(agent)
    if model is not None:
        lines.append(f"  model: {model.n_transitions} distinct transitions")
    return "\n".join(lines), whole


def _snapshot_line(path: Path) -> str:
    try:
        meta, _ = decode(path.read_bytes())
        status = f"row {meta['seq']}, {meta['episodes']} episodes"
    except (SnapshotError, OSError, KeyError) as error:
        status = f"DAMAGED ({error}): a restore falls back to the one before"
    return f"  snapshot {path.name}: {status}"


def show_state(state_dir: Path, directories: list[Path]) -> tuple[str, bool]:
    """:func:`show` of every learner directory, plus, for a deployment's state directory,
    each learned sub-task whose directory is missing and the episode counter."""
    parts = [show(directory) for directory in directories]
    if state_dir not in directories:
        present = {directory.name for directory in directories}
        parts += [(f"{state_dir / name}: MISSING (no journal, no snapshot)", False)
                  for name in LEARNED_SUBTASKS if name not in present]
        parts.append(_counter_line(state_dir / COUNTER_NAME))
    return "\n".join(text for text, _ in parts), all(ok for _, ok in parts)


def _counter_line(path: Path) -> tuple[str, bool]:
    if not path.exists():
        return f"{path}: none yet (episodes are numbered from 0)", True
    try:
        return f"{path}: next task episode {read_counter(path)}", True
    except StateError as error:
        return f"{path}: DAMAGED ({error})", False


def export(directory: Path, out: Path) -> tuple[Path, Path]:
    """Write ``<out>/<name>.npz`` and ``.json`` for the learner in ``directory``."""
    restored = open_read_only(directory)
    agent = restored.agent
    state = agent.state_dict()
    policy = np.array([int(np.argmax(agent.policy_values(s))) for s in range(agent.n_states)],
                      dtype=np.int64)
    arrays: dict[str, Any] = {**state.arrays, "policy": policy}
    document: dict[str, Any] = {
        "spec": msgspec.to_builtins(restored.spec),
        "progress": _progress(restored),
        "q": agent.q.tolist(),
        "policy": policy.tolist(),
        "policy_ties": "lowest action",
    }
    model = _model(agent)
    if model is not None:
        rows = model.rows()
        probability = rows.n / np.maximum(model.visits[rows.state, rows.action], 1)
        arrays |= {"model_state": rows.state, "model_action": rows.action,
                   "model_next_state": rows.next_state, "model_count": rows.n,
                   "model_probability": probability}
        document["model"] = [
            {"s": int(s), "a": int(a), "s_next": int(n), "count": int(c), "p": float(p)}
            for s, a, n, c, p in zip(rows.state, rows.action, rows.next_state, rows.n,
                                     probability, strict=True)
        ]
    plan = getattr(agent, "plan", None)
    if plan is not None:
        document["plan"] = {
            "successor": plan.successor.tolist(),
            "first_action": plan.first_action.tolist(),
            "cost": [c if math.isfinite(c) else None for c in plan.costs.tolist()],
            "value": plan.values.tolist(),
        }
    out.mkdir(parents=True, exist_ok=True)
    npz, js = out / f"{directory.name}.npz", out / f"{directory.name}.json"
    np.savez(npz, **arrays)
    js.write_text(json.dumps(document, indent=1) + "\n")
    return npz, js


def reset(directory: Path) -> list[Path]:
    """Delete the journal and snapshots of a learner directory (under its writer lock, so
    never while a controller writes there; the lock file and any set-aside damaged journal
    stay); returns what was deleted."""
    with DirectoryLock(directory):
        names = [JOURNAL_NAME, f"{JOURNAL_NAME}-wal", f"{JOURNAL_NAME}-shm"]
        files = [directory / name for name in names if (directory / name).exists()]
        files += SnapshotStore(directory).paths()
        for path in files:
            path.unlink()
    return files


def forget_fleet(directory: Path) -> list[Path]:
    """Delete a state directory's fleet ledger (:mod:`controller.fleet.ledger`), which counts
    what its learners learned: after a reset they hold none of it (the next start learns the
    fleet's knowledge again from the members' snapshots); returns what was deleted."""
    files = [directory / f"{LEDGER_NAME}{suffix}" for suffix in ("", "-wal", "-shm")]
    deleted = [path for path in files if path.exists()]
    for path in deleted:
        path.unlink()
    return deleted


def _model(agent: Agent) -> TransitionModel | None:
    model = getattr(agent, "model", None)
    return model if isinstance(model, TransitionModel) else None


def _progress(restored: Restored) -> dict[str, Any]:
    p = restored.progress
    return {"rows": p.seq, "steps": p.steps, "episodes": p.episodes,
            "open_episode_steps": p.episode_steps}


def _print(text: str) -> int:
    """Print ``text``; 0, or 141 (as a shell reports SIGPIPE) when the reader left early
    (``sspql state show DIR | head -1``), without a traceback."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 141
    return 0


def main(argv: list[str]) -> int:
    """``sspql state show|export|reset DIR``; ``show`` exits 1 when a part is missing or
    damaged (the report says which)."""
    parser = argparse.ArgumentParser(prog="sspql state", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("show", help="summarise the learned state").add_argument(
        "dir", type=Path)
    exporter = commands.add_parser("export", help="write Q, counts and model as .npz and JSON")
    exporter.add_argument("dir", type=Path)
    exporter.add_argument("--out", type=Path, required=True, help="output directory")
    resetter = commands.add_parser("reset", help="delete the journal and snapshots")
    resetter.add_argument("dir", type=Path)
    resetter.add_argument("--yes", action="store_true", help="really delete")
    args = parser.parse_args(argv)
    if args.command == "export":
        try:
            writable_dir("--out", args.out)
        except ValueError as error:
            return refuse(f"{parser.prog} export", error)
    directories = list(learner_dirs(args.dir))
    if not directories:
        print(f"sspql state: no learner journal in {args.dir}", file=sys.stderr)
        return 1
    try:
        if args.command == "show":
            text, whole = show_state(args.dir, directories)
            code = _print(text)
            return code or (0 if whole else 1)
        if args.command == "export":
            for directory in directories:
                for path in export(directory, args.out):
                    print(path)
        elif not args.yes:
            print(f"sspql state reset: this deletes every transition learned in "
                  f"{', '.join(map(str, directories))}; stop the controller, then pass --yes",
                  file=sys.stderr)
            return 1
        else:
            with contextlib.ExitStack() as locks:
                if args.dir not in directories:  # a state directory: its controller's lock
                    locks.enter_context(DirectoryLock(args.dir))
                for directory in directories:
                    for path in reset(directory):
                        print(f"deleted {path}")
                for path in forget_fleet(args.dir):  # what the ledger says was learned
                    print(f"deleted {path}")
    except (StateError, JournalError, ValueError) as error:
        print(f"sspql state {args.command}: {error}", file=sys.stderr)
        return 1
    return 0
