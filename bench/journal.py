"""``sspql bench journal``: what durable learning costs per transition and per restart.

- **Per transition**: :meth:`DurableLearner.record_step` on the task's learner (SSPQL, 432
  states x 4 actions): the Q and model update, the RNG state, and the SQLite commit with its
  fsync (WAL, ``synchronous=FULL``); and the bare journal append alone, to separate the disk's
  share. Also ``end_episode`` (the replan plus one journaled row).
- **Restart to resume**: opening a learner directory whose newest snapshot is followed by ``N``
  transitions (``N`` = 0, 1000, 10000 by default, plus their episode-end rows): snapshot load
  plus replay, i.e. the time from process start-up to the first action, excluding Python's
  own start.

Transitions are synthetic (uniform next states, seeded); an episode ends on one of the 24
region-A states or after 50 steps, so replans happen as often as in the task. The state
directory is a temporary directory on the same filesystem as ``--out`` (the fsync cost is the
disk's). Results go to ``DIR/journal.json`` and are printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.stats import summary
from controller.durable import AgentSpec, DurableLearner
from controller.durable.journal import Journal
from controller.task.discretiser import Discretiser
from controller.task.primitives import Primitive
from runtime.options import refuse, writable_dir

EPISODE_STEPS = 50


def task_spec() -> AgentSpec:
    """The task's approach learner (SSPQL over every discretiser state, goals region A)."""
    discretiser = Discretiser()
    return AgentSpec("sspql", discretiser.n_states, len(Primitive), seed=0,
                     goal_states=discretiser.region_a_states())


def learn_synthetic(learner: DurableLearner, steps: int, rng: np.random.Generator,
                    timings: dict[str, list[float]] | None = None) -> None:
    """``steps`` synthetic transitions (uniform next states; an episode ends in a goal state
    or after :data:`EPISODE_STEPS`), timing record_step and end_episode if asked."""
    goals = set(learner.spec.goal_states or ())
    s, in_episode = int(rng.integers(learner.spec.n_states)), 0
    for _ in range(steps):
        a = learner.act(s)
        s_next = int(rng.integers(learner.spec.n_states))
        terminated = s_next in goals
        started = time.perf_counter()
        learner.record_step(s, a, float(terminated), s_next, terminated)
        if timings is not None:
            timings["record_step"].append(time.perf_counter() - started)
        s, in_episode = s_next, in_episode + 1
        if terminated or in_episode == EPISODE_STEPS:
            started = time.perf_counter()
            learner.end_episode()
            if timings is not None:
                timings["end_episode"].append(time.perf_counter() - started)
            s, in_episode = int(rng.integers(learner.spec.n_states)), 0


def per_transition(root: Path, steps: int) -> dict[str, dict[str, float]]:
    """Latency of record_step, end_episode and a bare journal append."""
    timings: dict[str, list[float]] = {"record_step": [], "end_episode": []}
    with DurableLearner(root / "cost", task_spec(), snapshot_every=10**9) as learner:
        learn_synthetic(learner, steps, np.random.default_rng(1), timings)
    bare: list[float] = []
    with Journal(root / "bare.sqlite") as journal:
        for k in range(steps):
            started = time.perf_counter()
            journal.append_step(k % 432, k % 4, 0.0, (k + 1) % 432, False, "{}")
            bare.append(time.perf_counter() - started)
    return {name: summary(np.asarray(samples) * 1e6, (50, 99), unit="us")
            for name, samples in {**timings, "journal_append": bare}.items()}


def restart(root: Path, replay_steps: list[int], repeats: int) -> list[dict[str, float]]:
    """Time to open a learner whose snapshot is followed by each number of transitions (and
    the episode ends among them)."""
    results = []
    for steps in replay_steps:
        directory = root / f"restart-{steps}"
        rng = np.random.default_rng(2)
        learner = DurableLearner(directory, task_spec(), snapshot_every=10**9)
        try:
            learn_synthetic(learner, 2000, rng)  # some experience in the snapshot
            learner.snapshot()
            learn_synthetic(learner, steps, rng)
            target = learner.progress.seq
        finally:
            learner.close()  # as a kill would: no snapshot of the last ``steps``
        seconds, replayed = [], 0
        for _ in range(repeats):
            started = time.perf_counter()
            resumed = DurableLearner(directory, task_spec())
            seconds.append(time.perf_counter() - started)
            replayed = resumed.report.replayed
            assert resumed.progress.seq == target
            resumed.close()
        results.append({"steps_after_snapshot": steps, "rows_after_snapshot": replayed,
                        "median_ms": statistics.median(seconds) * 1e3,
                        "max_ms": max(seconds) * 1e3})
    return results


def main(argv: list[str]) -> int:
    """``sspql bench journal --out DIR [--steps N] [--replay 0,1000,10000]``."""
    parser = argparse.ArgumentParser(prog="sspql bench journal", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="results directory")
    parser.add_argument("--steps", type=int, default=2000, help="transitions timed")
    parser.add_argument("--replay", default="0,1000,10000",
                        help="comma-separated transitions journaled after the snapshot")
    parser.add_argument("--repeats", type=int, default=3, help="restarts timed per size")
    args = parser.parse_args(argv)
    replay = [int(n) for n in args.replay.split(",") if n]
    try:
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    with tempfile.TemporaryDirectory(dir=args.out, prefix="journal-bench-") as scratch:
        costs = per_transition(Path(scratch), args.steps)
        restarts = restart(Path(scratch), replay, args.repeats)
    results = {"per_transition": costs, "restart_to_resume": restarts}
    (args.out / "journal.json").write_text(json.dumps(results, indent=2) + "\n")
    for name, stats in costs.items():
        print(f"{name:>15}: p50 {stats['p50_us']:8.0f} us   p99 {stats['p99_us']:8.0f} us   "
              f"max {stats['max_us']:8.0f} us   (n={stats['n']:.0f})")
    for entry in restarts:
        print(f"restart + replay of {entry['steps_after_snapshot']:>6.0f} steps "
              f"({entry['rows_after_snapshot']:.0f} rows): "
              f"median {entry['median_ms']:8.1f} ms   max {entry['max_ms']:8.1f} ms")
    return 0
