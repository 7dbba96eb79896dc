"""``sspql state show|export|reset DIR``: look at, export or erase the learned state.

``DIR`` is the deployment's ``state.dir`` (one learner directory per learned sub-task) or one
learner directory. ``show`` and ``export`` only read: they restore each learner in memory
(snapshot + journal replay) and may run while the controller runs. ``reset`` deletes the
journal and snapshots (only those files) and asks for ``--yes``; stop the controller first.

``export --out OUT`` writes, per learner, ``OUT/<name>.npz`` (the learner's own arrays: Q,
goals, model keys and counts, plan; plus the greedy policy and the model decoded into
``model_state``, ``model_action``, ``model_next_state``, ``model_count``,
``model_probability``) and ``OUT/<name>.json`` (spec, progress, Q, policy, the model's
transitions with counts and probabilities, and the plan; infinite costs as null).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from controller.durable.journal import JournalError
from controller.durable.snapshot import SnapshotError, SnapshotStore, decode
from controller.durable.store import (
    JOURNAL_NAME,
    Restored,
    StateError,
    learner_dirs,
    open_read_only,
)
from controller.learning import Agent, TransitionModel
from interfaces.options import refuse, writable_dir


def show(directory: Path) -> str:
    """A report of one learner directory: spec, progress, snapshots, what was learned."""
    restored = open_read_only(directory)
    spec, progress, report = restored.spec, restored.progress, restored.report
    agent = restored.agent
    lines = [
        f"{directory}: learner {spec.name!r}, {spec.n_states} states x {spec.n_actions} "
        f"actions, seed {spec.seed}",
        f"  journal: {progress.seq} rows, {progress.steps} steps, {progress.episodes} episodes"
        + (f", episode open ({progress.episode_steps} steps)" if progress.episode_steps else ""),
    ]
    for path in SnapshotStore(directory).paths():
        try:
            meta, _ = decode(path.read_bytes())
            status = f"row {meta['seq']}, {meta['episodes']} episodes"
        except (SnapshotError, OSError) as error:
            status = f"DAMAGED ({error})"
        lines.append(f"  snapshot {path.name}: {status}")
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
    return "\n".join(lines)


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
    """Delete the journal and snapshots of a learner directory; returns what was deleted."""
    names = [JOURNAL_NAME, f"{JOURNAL_NAME}-wal", f"{JOURNAL_NAME}-shm"]
    files = [directory / name for name in names if (directory / name).exists()]
    files += SnapshotStore(directory).paths()
    for path in files:
        path.unlink()
    return files


def _model(agent: Agent) -> TransitionModel | None:
    model = getattr(agent, "model", None)
    return model if isinstance(model, TransitionModel) else None


def _progress(restored: Restored) -> dict[str, Any]:
    p = restored.progress
    return {"rows": p.seq, "steps": p.steps, "episodes": p.episodes,
            "open_episode_steps": p.episode_steps}


def main(argv: list[str]) -> int:
    """``sspql state show|export|reset DIR``."""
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
            print("\n".join(show(directory) for directory in directories))
        elif args.command == "export":
            for directory in directories:
                for path in export(directory, args.out):
                    print(path)
        elif not args.yes:
            print(f"sspql state reset: this deletes every transition learned in "
                  f"{', '.join(map(str, directories))}; stop the controller, then pass --yes",
                  file=sys.stderr)
            return 1
        else:
            for directory in directories:
                for path in reset(directory):
                    print(f"deleted {path}")
    except (StateError, JournalError, ValueError) as error:
        print(f"sspql state {args.command}: {error}", file=sys.stderr)
        return 1
    return 0
