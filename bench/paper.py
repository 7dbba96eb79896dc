"""``sspql bench paper``: the paper's Figs. 9-11 with statistics, and the best achievable.

Steps per episode of ``approach`` from initial configurations "a" and "b" (Figs. 9, 10) and of
``turn`` (Fig. 11), for SSPQL and Q-learning with the paper's parameters (gamma = alpha = 0.8,
epsilon = 0.1, w_ssp = 1.5), over many seeds: the mean and its 95% confidence interval per
episode. Beside them the expected steps of the optimal policy of the discretised task
(:mod:`bench.optimal`: value iteration on a model sampled from the simulator, then run in it).

Target: SSPQL's total approach steps over the episodes at most half of Q-learning's, in both
configurations. ``--ablation`` varies omega, kappa, w_ssp and the replanning frequency one at
a time around the chosen values, to show what the ratio depends on.

Writes ``DIR/results.json`` (``{"approach_a": {"sspql": [[steps per episode] per seed],
"qlearning": [...], "optimal": mean}, "approach_b": ..., "turn": ..., "ratio": ...}``) and
``DIR/paper.png``. Seeds run in parallel worker processes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.optimal import (
    landing_outcomes,
    make_env,
    run_policy,
    sample_counts,
    transition_probabilities,
    value_iteration,
)
from bench.stats import interval
from controller.learning import train
from controller.task import Discretiser, make_approach_agent, make_turn_agent, task_params
from sim.progress import ProgressBar

TASKS = ("approach_a", "approach_b", "turn")
LEARNERS = ("sspql", "qlearning")

ABLATION: dict[str, Sequence[Any]] = {
    "omega": (0.0, 0.4, 1.0, 2.0),
    "kappa": (0.0, 0.25, 0.5, 1.0, 2.0),
    "w_ssp": (0.5, 1.5, 5.0),
    "replan": ("episode", 25, 10, 1),
}
"""Values tried per SSPQL parameter by ``--ablation``, the others held at
:data:`controller.task.SSPQL_PARAMS` (kappa 0.25, replanning every 10 steps, the paper's
w_ssp)."""


@dataclass(frozen=True)
class LearningRun:
    """One learner on one sub-task with one seed."""

    task: str
    learner: str
    seed: int
    episodes: int
    overrides: tuple[tuple[str, Any], ...] = field(default=())
    """Learner parameters that differ from :func:`controller.task.task_params`."""


def run_learning(run: LearningRun) -> tuple[LearningRun, list[int], float]:
    """Steps per episode of ``run`` (a fresh agent; env resets seeded by the run's seed) and
    the CPU seconds they took (env and learner)."""
    overrides = dict(run.overrides)
    if run.task == "turn":
        agent = make_turn_agent(run.learner, seed=run.seed, **overrides)
    else:
        agent = make_approach_agent(run.learner, seed=run.seed, **overrides)
    env = make_env(run.task)
    start = time.process_time()
    try:
        return run, train(agent, env, run.episodes, seed=run.seed), time.process_time() - start
    finally:
        env.close()


@dataclass(frozen=True)
class ModelChunk:
    """Sampling the transition model of one sub-task over a slice [start, stop) of the full
    state ids (``turn`` samples only those in region "A")."""

    task: str
    samples: int
    seed: int
    start: int
    stop: int


def run_model_chunk(chunk: ModelChunk) -> tuple[ModelChunk, np.ndarray]:
    """Counts ``N[s, a, s']`` sampled for the chunk's states."""
    counts = sample_counts(chunk.task, chunk.samples, chunk.seed, range(chunk.start, chunk.stop))
    return chunk, counts


@dataclass(frozen=True)
class PolicyRun:
    """A fixed policy run for some episodes on one sub-task (epsilon-greedy)."""

    task: str
    policy: tuple[int, ...]
    episodes: int
    seed: int
    epsilon: float


def run_fixed_policy(run: PolicyRun) -> tuple[PolicyRun, list[int], np.ndarray]:
    """Steps per episode of the run's policy, and the transitions it saw (``N[s, a, s']``)."""
    env = make_env(run.task)
    n = len(run.policy)
    counts = np.zeros((n, 4, n + 1))
    try:
        steps = run_policy(
            env, np.array(run.policy), run.episodes, run.seed, epsilon=run.epsilon, counts=counts
        )
        return run, steps, counts
    finally:
        env.close()


def parallel(
    work: Callable[[Any], Any], jobs: Sequence[Any], workers: int, bar: ProgressBar
) -> list[Any]:
    """``work`` over ``jobs`` in ``workers`` processes (in-process for one), with progress."""
    results: list[Any] = []
    if workers <= 1:
        for job in jobs:
            results.append(work(job))
            bar.update()
        return results
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers) as pool:
        for result in pool.imap_unordered(work, jobs):
            results.append(result)
            bar.update()
    return results


def model_name(task: str) -> str:
    """The sub-task whose model a bench task uses: both approach configurations share one."""
    return "turn" if task == "turn" else "approach"


def solve(counts: dict[str, np.ndarray]) -> dict[str, tuple[int, ...]]:
    """The value-iteration policy of each sub-task's counted model."""
    discretiser = Discretiser()
    policies = {}
    for name, n in counts.items():
        reward, terminal = landing_outcomes(name, discretiser)
        policy, _ = value_iteration(transition_probabilities(n), reward, terminal)
        policies[name] = tuple(int(a) for a in policy)
    return policies


def sampled_counts(
    samples: int, seed: int, workers: int, bar: ProgressBar, chunks: int
) -> dict[str, np.ndarray]:
    """Counts of ``approach`` and ``turn`` from placements in every cell (:mod:`bench.optimal`)."""
    n = Discretiser().n_states
    bounds = np.linspace(0, n, chunks + 1).astype(int)
    jobs = [
        ModelChunk("approach", samples, seed + index, int(start), int(stop))
        for index, (start, stop) in enumerate(zip(bounds[:-1], bounds[1:], strict=True))
    ]
    jobs.append(ModelChunk("turn", samples, seed + chunks, 0, n))
    totals: dict[str, np.ndarray] = {}
    for chunk, counts in parallel(run_model_chunk, jobs, workers, bar):
        totals[chunk.task] = totals.get(chunk.task, 0) + counts
    return totals


def optimal(
    tasks: list[str], samples: int, episodes: int, rounds: int, epsilon: float, workers: int
) -> dict[str, dict[str, Any]]:
    """Per task: the optimal policy's mean steps run epsilon-greedy ("optimal") and greedy.

    The model sampled from placements is refined ``rounds`` times with the transitions of
    ``episodes`` epsilon-greedy episodes per task of the current policy, then solved again.
    """
    chunks = 8
    bar = ProgressBar(chunks + 1, "sampling the model for the optimal policy")
    counts = sampled_counts(samples, seed=10_000, workers=workers, bar=bar, chunks=chunks)
    bar.close()
    policies = solve(counts)
    bar = ProgressBar(rounds * len(tasks) + 2 * len(tasks), "optimal policy: refine and run")
    for index in range(rounds):
        jobs = [
            PolicyRun(task, policies[model_name(task)], episodes, 30_000 + 1000 * index, epsilon)
            for task in tasks
        ]
        for run, _, seen in parallel(run_fixed_policy, jobs, workers, bar):
            counts[model_name(run.task)] += seen
        policies = solve(counts)
    jobs = [
        PolicyRun(task, policies[model_name(task)], episodes, 20_000, e)
        for task in tasks
        for e in (epsilon, 0.0)
    ]
    results: dict[str, dict[str, Any]] = {task: {} for task in tasks}
    for run, steps, _ in parallel(run_fixed_policy, jobs, workers, bar):
        key = "optimal" if run.epsilon > 0.0 else "optimal_greedy"
        results[run.task][key] = float(np.mean(steps))
        results[run.task][f"{key}_steps"] = steps
        results[run.task]["optimal_policy"] = list(run.policy)
    bar.close()
    return results


def total_ratio(sspql: list[list[int]], qlearning: list[list[int]]) -> float:
    """Total steps of SSPQL over total steps of Q-learning (all seeds and episodes)."""
    return float(np.sum(sspql)) / float(np.sum(qlearning))


def bench(
    seeds: int,
    episodes: int,
    *,
    workers: int = 2,
    samples: int = 16,
    optimal_episodes: int = 50,
    refine_rounds: int = 3,
    tasks: Iterable[str] = TASKS,
) -> dict[str, Any]:
    """Run the comparison and the optimal policies; the results dictionary of ``results.json``."""
    tasks = list(tasks)
    started = time.perf_counter()
    runs = [
        LearningRun(task, learner, seed, episodes)
        for task in tasks
        for learner in LEARNERS
        for seed in range(seeds)
    ]
    runs.sort(key=lambda run: (run.task == "turn", run.learner != "qlearning"))  # long first
    bar = ProgressBar(len(runs), "learning")
    learned = parallel(run_learning, runs, workers, bar)
    bar.close()
    results: dict[str, Any] = {
        task: {learner: [[] for _ in range(seeds)] for learner in LEARNERS} for task in tasks
    }
    cpu: dict[str, float] = {}
    for run, steps, seconds in learned:
        results[run.task][run.learner][run.seed] = steps
        cpu[run.task] = cpu.get(run.task, 0.0) + seconds
    learning_time = time.perf_counter() - started

    epsilon = float(task_params("sspql")["epsilon"])
    best = optimal(tasks, samples, optimal_episodes, refine_rounds, epsilon, workers)
    for task in tasks:
        results[task].update(best[task])

    for task in tasks:
        entry = results[task]
        entry["ratio"] = total_ratio(entry["sspql"], entry["qlearning"])
        entry["steps_per_cpu_second"] = (
            float(np.sum(entry["sspql"]) + np.sum(entry["qlearning"])) / cpu[task]
        )
        for learner in LEARNERS:
            mean, low, high = interval(entry[learner])
            entry[f"{learner}_mean"] = mean.tolist()
            entry[f"{learner}_ci95"] = [low.tolist(), high.tolist()]
    results["ratio"] = {task: results[task]["ratio"] for task in tasks if task != "turn"}
    results["config"] = {
        "seeds": seeds,
        "episodes": episodes,
        "params": {learner: task_params(learner) for learner in LEARNERS},
        "model_samples_per_state_action": samples,
        "optimal_episodes": optimal_episodes,
        "optimal_refine_rounds": refine_rounds,
        "optimal_epsilon": epsilon,
        "learning_seconds": round(learning_time, 1),
        "total_seconds": round(time.perf_counter() - started, 1),
    }
    return results


def ablation(seeds: int, episodes: int, *, workers: int = 2) -> dict[str, Any]:
    """SSPQL's total approach steps when one parameter varies, against Q-learning's."""
    approaches = ("approach_a", "approach_b")
    variants: list[tuple[str, Any]] = [
        (name, v) for name, values in ABLATION.items() for v in values
    ]
    jobs = [
        LearningRun(task, "qlearning", seed, episodes)
        for task in approaches
        for seed in range(seeds)
    ]
    jobs += [
        LearningRun(task, "sspql", seed, episodes, ((name, value),))
        for name, value in variants
        for task in approaches
        for seed in range(seeds)
    ]
    bar = ProgressBar(len(jobs), "ablation")
    done = parallel(run_learning, jobs, workers, bar)
    bar.close()
    totals: dict[tuple[str, tuple[tuple[str, Any], ...]], list[int]] = {}
    for run, steps, _ in done:
        totals.setdefault((run.task, run.overrides if run.learner == "sspql" else ()), []).append(
            int(sum(steps))
        )
    q = {task: float(np.mean(totals[(task, ())])) for task in approaches}
    table = []
    for name, value in variants:
        row: dict[str, Any] = {"parameter": name, "value": value}
        for task in approaches:
            mean = float(np.mean(totals[(task, ((name, value),))]))
            row[task] = {"total_steps": mean, "ratio": mean / q[task]}
        table.append(row)
    return {
        "qlearning_total_steps": q,
        "sspql": table,
        "held": task_params("sspql"),
        "seeds": seeds,
        "episodes": episodes,
    }


def plot(results: dict[str, Any], path: Path) -> None:
    """Figs. 9-11 side by side: mean and 95% interval per learner, the optimal policy's line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {
        "approach_a": "approach, configuration a (Fig. 9)",
        "approach_b": "approach, configuration b (Fig. 10)",
        "turn": "turn (Fig. 11)",
    }
    tasks = [task for task in TASKS if task in results]
    figure, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 4.2), squeeze=False)
    for axis, task in zip(axes[0], tasks, strict=True):
        entry = results[task]
        for learner, colour in (("sspql", "tab:red"), ("qlearning", "tab:blue")):
            mean = np.array(entry[f"{learner}_mean"])
            low, high = (np.array(v) for v in entry[f"{learner}_ci95"])
            episodes = np.arange(1, len(mean) + 1)
            axis.plot(episodes, mean, color=colour, label=f"{learner} (mean)")
            axis.fill_between(episodes, low, high, color=colour, alpha=0.2)
        axis.axhline(
            entry["optimal"], color="k", linestyle="--", label="optimal policy (epsilon-greedy)"
        )
        axis.set_title(titles[task] + (f"\nSSPQL/Q total = {entry['ratio']:.2f}"))
        axis.set_ylim(bottom=0.0)
        axis.set_xlabel("episode")
        axis.set_ylabel("steps per episode")
        axis.legend()
    seeds = results["config"]["seeds"]
    figure.suptitle(f"Steps per episode, mean and 95% interval over {seeds} seeds")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def summary(results: dict[str, Any]) -> str:
    """The lines printed at the end: ratios and optimal steps per sub-task."""
    lines = []
    for task in TASKS:
        if task not in results:
            continue
        entry = results[task]
        lines.append(
            f"{task}: total steps sspql {int(np.sum(entry['sspql']))}, qlearning "
            f"{int(np.sum(entry['qlearning']))}, ratio {entry['ratio']:.3f}; "
            f"optimal policy {entry['optimal']:.1f} steps/episode epsilon-greedy, "
            f"{entry['optimal_greedy']:.1f} greedy"
        )
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    """``sspql bench paper [--seeds N] [--episodes E] [--out DIR] [--ablation]``."""
    parser = argparse.ArgumentParser(prog="sspql bench paper", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds per learner and sub-task")
    parser.add_argument("--episodes", type=int, default=30, help="episodes per seed")
    parser.add_argument("--out", type=Path, default=Path("runs/paper"), help="output directory")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument(
        "--samples",
        type=int,
        default=16,
        help="model samples per state and action for the optimal policy",
    )
    parser.add_argument(
        "--optimal-episodes", type=int, default=50, help="episodes the optimal policy is run for"
    )
    parser.add_argument(
        "--ablation",
        action="store_true",
        help="also vary omega, kappa, w_ssp and replan (writes ablation.json)",
    )
    parser.add_argument(
        "--ablation-seeds", type=int, default=6, help="seeds per ablation variant and config"
    )
    args = parser.parse_args(argv)
    for name in ("seeds", "episodes", "workers", "samples", "optimal_episodes", "ablation_seeds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    results = bench(
        args.seeds,
        args.episodes,
        workers=args.workers,
        samples=args.samples,
        optimal_episodes=args.optimal_episodes,
    )
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    plot(results, args.out / "paper.png")
    print(summary(results))
    if args.ablation:
        table = ablation(args.ablation_seeds, args.episodes, workers=args.workers)
        (args.out / "ablation.json").write_text(json.dumps(table, indent=1))
        for row in table["sspql"]:
            print(
                f"{row['parameter']}={row['value']}: ratio a {row['approach_a']['ratio']:.3f}, "
                f"b {row['approach_b']['ratio']:.3f}"
            )
    print(f"wrote {args.out / 'results.json'} and {args.out / 'paper.png'}")
    return 0
