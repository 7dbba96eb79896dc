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
``DIR/paper.png``. Seeds run in parallel worker processes, the optimal policy's sampling and
refinements beside them (:func:`concurrently`); each learning run is appended to
``DIR/learning.jsonl`` as it finishes (``{"task", "learner", "seed", "steps", "success"}``), so
an interrupted bench keeps every finished run.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import multiprocessing.pool
import queue
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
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
from bench.stats import interval, rate_interval
from controller.learning import train
from controller.task import Discretiser, make_approach_agent, make_turn_agent, presets, task_params
from controller.task.presets import without
from runtime.options import check_at_least, refuse, writable_dir
from runtime.runs import append_record, count_records
from sim.envs import TaskSimConfig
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
    undone: tuple[str, ...] = ()
    """Changes of the robot's task undone (:mod:`controller.task.presets`)."""


@dataclass(frozen=True)
class Learned:
    """What a :class:`LearningRun` gave: steps and success per episode, CPU seconds."""

    run: LearningRun
    steps: list[int]
    success: list[bool]
    cpu_s: float


def sim_config(undone: tuple[str, ...]) -> TaskSimConfig:
    """The simulator's task with ``undone`` changes of the robot's task undone."""
    return without(TaskSimConfig(), undone)


def run_learning(run: LearningRun) -> Learned:
    """Steps and success per episode of ``run`` (a fresh agent; env resets seeded by the run's
    seed) and the CPU seconds they took (env and learner)."""
    overrides = dict(run.overrides)
    if run.task == "turn":
        agent = make_turn_agent(run.learner, seed=run.seed, **overrides)
    else:
        agent = make_approach_agent(run.learner, seed=run.seed, **overrides)
    env = make_env(run.task, sim_config(run.undone))
    start = time.process_time()
    try:
        steps = train(agent, env, run.episodes, seed=run.seed)
        return Learned(run, steps, list(env.successes), time.process_time() - start)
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
    undone: tuple[str, ...] = ()


def run_model_chunk(chunk: ModelChunk) -> tuple[ModelChunk, np.ndarray]:
    """Counts ``N[s, a, s']`` sampled for the chunk's states."""
    states = range(chunk.start, chunk.stop)
    counts = sample_counts(chunk.task, chunk.samples, chunk.seed, states, sim_config(chunk.undone))
    return chunk, counts


@dataclass(frozen=True)
class PolicyRun:
    """A fixed policy run for some episodes on one sub-task (epsilon-greedy)."""

    task: str
    policy: tuple[int, ...]
    episodes: int
    seed: int
    epsilon: float
    undone: tuple[str, ...] = ()


def run_fixed_policy(run: PolicyRun) -> tuple[PolicyRun, list[int], list[bool], np.ndarray]:
    """Steps and success per episode of the run's policy, and the transitions it saw
    (``N[s, a, s']``)."""
    env = make_env(run.task, sim_config(run.undone))
    n = len(run.policy)
    counts = np.zeros((n, 4, n + 1))
    try:
        steps = run_policy(
            env, np.array(run.policy), run.episodes, run.seed, epsilon=run.epsilon, counts=counts
        )
        return run, steps, list(env.successes), counts
    finally:
        env.close()


_shared: dict[int, multiprocessing.pool.Pool] = {}
"""The pools of :func:`worker_pool` blocks now open, by size."""


@contextmanager
def worker_pool(workers: int) -> Iterator[None]:
    """One pool of ``workers`` processes for every :func:`parallel` call of that size inside
    the block: a worker costs a second or two of CPU to start (it imports numpy, scipy,
    filterpy and the simulator), and a bench calls :func:`parallel` five times or more."""
    if workers <= 1 or workers in _shared:
        yield
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_ignore_sigint) as pool:
        _shared[workers] = pool
        try:
            yield
        finally:
            del _shared[workers]


def parallel(
    work: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int,
    bar: ProgressBar,
    on_result: Callable[[Any], None] | None = None,
) -> list[Any]:
    """``work`` over ``jobs`` in ``workers`` processes (in-process for one; the pool of an
    enclosing :func:`worker_pool`, else a pool of its own), with progress; ``on_result`` gets
    each result as it comes. The workers ignore SIGINT: a Ctrl-C reaches this process only,
    which ends the pool."""
    results: list[Any] = []

    def done(result: Any) -> None:
        results.append(result)
        if on_result is not None:
            on_result(result)

    concurrently([Stage(work, list(jobs), done)], [], workers, bar)
    return results


@dataclass
class Stage:
    """Jobs that may run in any order, each result passed to ``done`` as it comes."""

    work: Callable[[Any], Any]
    jobs: list[Any]
    done: Callable[[Any], None]


Plan = Generator[list[Stage], None, None]
"""A chain of stages (each list of stages yielded once the results of the one before are all
in): work whose next jobs depend on the last ones' results, e.g. the optimal policy's
refinements."""


def concurrently(first: list[Stage], plans: list[Plan], workers: int, bar: ProgressBar) -> None:
    """Run every job of the stages ``first`` and of the ``plans`` in ``workers`` processes,
    a worker taking a plan's ready job before any of ``first`` (a plan's chain is the longest
    path of the work: it never waits behind independent jobs), else the next of ``first`` in
    order (give them longest first). With one worker, the plans run first, then ``first``.

    A chain of a few jobs per stage would leave a worker idle on its own; run beside other
    work, no worker idles while jobs remain."""
    ready: deque[tuple[Stage, Any]] = deque()
    waiting: dict[int, tuple[Plan, int]] = {}  # plan id -> (plan, results still to come)
    stage_of: dict[int, int] = {}  # id of a stage -> its plan id

    def advance(key: int, plan: Plan) -> None:
        """Queue the plan's next stages (it has ended when there are none)."""
        for stages in plan:
            jobs = [(stage, job) for stage in stages for job in stage.jobs]
            if jobs:
                for stage in stages:
                    stage_of[id(stage)] = key
                ready.extend(jobs)
                waiting[key] = (plan, len(jobs))
                return
        waiting.pop(key, None)

    def finish(stage: Stage, result: Any) -> None:
        stage.done(result)
        bar.update()
        key = stage_of.get(id(stage))
        if key is None:
            return
        plan, left = waiting[key]
        if left > 1:
            waiting[key] = (plan, left - 1)
        else:
            advance(key, plan)

    for key, plan in enumerate(plans):
        advance(key, plan)
    rest = deque((stage, job) for stage in first for job in stage.jobs)
    if workers <= 1:
        for jobs in (ready, rest):
            while jobs:
                stage, job = jobs.popleft()
                finish(stage, stage.work(job))
        return
    results: queue.SimpleQueue[tuple[Stage, Any, bool]] = queue.SimpleQueue()

    def reply(stage: Stage, ok: bool) -> Callable[[Any], None]:
        """The pool's callback of a job of ``stage``: its result (or error) to this thread."""
        return lambda result: results.put((stage, result, ok))

    with worker_pool(workers):
        pool = _shared[workers]
        running = 0
        while True:
            while running < workers and (ready or rest):
                stage, job = (ready or rest).popleft()
                pool.apply_async(
                    stage.work,
                    (job,),
                    callback=reply(stage, True),
                    error_callback=reply(stage, False),
                )
                running += 1
            if not running:
                return
            stage, result, ok = results.get()
            running -= 1
            if not ok:
                raise result
            finish(stage, result)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def model_name(task: str) -> str:
    """The sub-task whose model a bench task uses: both approach configurations share one."""
    return "turn" if task == "turn" else "approach"


def solve(counts: dict[str, np.ndarray]) -> dict[str, tuple[int, ...]]:
    """The value-iteration policy of each sub-task's counted model: the most likely success
    in the fewest steps (the task's own rewards' shaping and penalties serve learning; the
    goal they serve is this one)."""
    discretiser = Discretiser()
    policies = {}
    for name, n in counts.items():
        reward, terminal = landing_outcomes(name, discretiser)
        policy, _ = value_iteration(transition_probabilities(n), reward, terminal)
        policies[name] = tuple(int(a) for a in policy)
    return policies


def model_chunks(
    samples: int,
    seed: int,
    chunks: int,
    undone: tuple[str, ...] = (),
    models: Iterable[str] = ("approach", "turn"),
) -> list[ModelChunk]:
    """The jobs sampling the sub-tasks' ``models`` ("approach", "turn") from placements in
    every cell (:mod:`bench.optimal`): the approach states in ``chunks`` slices."""
    n = Discretiser().n_states
    bounds = np.linspace(0, n, chunks + 1).astype(int)
    models = set(models)
    jobs = []
    if "approach" in models:
        jobs += [
            ModelChunk("approach", samples, seed + index, int(start), int(stop), undone)
            for index, (start, stop) in enumerate(zip(bounds[:-1], bounds[1:], strict=True))
        ]
    if "turn" in models:
        jobs.append(ModelChunk("turn", samples, seed + chunks, 0, n, undone))
    return jobs


def optimal(
    tasks: list[str],
    samples: int,
    episodes: int,
    rounds: int,
    epsilon: float,
    workers: int,
    undone: tuple[str, ...] = (),
) -> dict[str, dict[str, Any]]:
    """Per task: the optimal policy's mean steps and success rate run epsilon-greedy
    ("optimal", "optimal_success") and greedy ("optimal_greedy", ...): :func:`optimal_plan`
    run on its own."""
    results: dict[str, dict[str, Any]] = {}
    bar = ProgressBar(optimal_jobs(tasks, rounds), "optimal policy: sample, refine and run")
    concurrently([], [optimal_plan(tasks, samples, episodes, rounds, epsilon, undone, results)],
                 workers, bar)
    bar.close()
    return results


MODEL_CHUNKS = 8
"""Slices of the approach model's states sampled as separate jobs."""


def optimal_jobs(tasks: list[str], rounds: int) -> int:
    """How many jobs :func:`optimal_plan` runs (for progress)."""
    models = {model_name(task) for task in tasks}
    chunks = MODEL_CHUNKS * ("approach" in models) + ("turn" in models)
    return chunks + rounds * len(tasks) + 2 * len(tasks)


def optimal_plan(
    tasks: list[str],
    samples: int,
    episodes: int,
    rounds: int,
    epsilon: float,
    undone: tuple[str, ...],
    results: dict[str, dict[str, Any]],
) -> Plan:
    """The optimal policies' stages (:data:`Plan`), the results put in ``results`` (per task,
    see :func:`optimal`).

    The model sampled from placements is refined ``rounds`` times with the transitions of
    ``episodes`` epsilon-greedy episodes per task of the current policy, then solved again.
    """
    models = {model_name(task) for task in tasks}
    counts: dict[str, np.ndarray] = {}

    def add(done: tuple[Any, np.ndarray]) -> None:
        """Add a job's counts (integers in floats: any order gives the same sums)."""
        name = model_name(done[0].task)
        counts[name] = counts.get(name, 0) + done[-1]

    yield [Stage(run_model_chunk, model_chunks(samples, 10_000, MODEL_CHUNKS, undone, models),
                 add)]
    policies = solve(counts)
    for index in range(rounds):
        yield [Stage(run_fixed_policy, [
            PolicyRun(
                task, policies[model_name(task)], episodes, 30_000 + 1000 * index, epsilon, undone
            )
            for task in tasks
        ], add)]
        policies = solve(counts)
    finals: list[tuple[PolicyRun, list[int], list[bool], np.ndarray]] = []
    yield [Stage(run_fixed_policy, [
        PolicyRun(task, policies[model_name(task)], episodes, 20_000, e, undone)
        for task in tasks
        for e in (epsilon, 0.0)
    ], finals.append)]
    for task in tasks:
        results[task] = {}
    for run, steps, success, _ in sorted(finals, key=lambda final: final[0].epsilon):
        key = "optimal" if run.epsilon > 0.0 else "optimal_greedy"
        results[run.task][key] = float(np.mean(steps))
        results[run.task][f"{key}_steps"] = steps
        results[run.task][f"{key}_success"] = float(np.mean(success))
        results[run.task]["optimal_policy"] = list(run.policy)


def total_ratio(sspql: list[list[int]], qlearning: list[list[int]]) -> float:
    """Total steps of SSPQL over total steps of Q-learning (all seeds and episodes)."""
    return float(np.sum(sspql)) / float(np.sum(qlearning))


WINDOW = 10
"""Episodes per window of the windowed figures (1-10, 11-20, 21-30 of the paper's 30)."""


def windows(
    steps: list[list[int]], success: list[list[bool]], optimal_steps: float
) -> list[dict[str, Any]]:
    """Per window of :data:`WINDOW` episodes: the success rate and the mean steps as a
    multiple of the optimal policy's, each with its 95% interval over seeds."""
    rows = []
    episodes = len(steps[0]) if steps else 0
    for first in range(0, episodes, WINDOW):
        last = min(first + WINDOW, episodes)
        rates = [float(np.mean(seed[first:last])) for seed in success]
        ratios = [float(np.mean(seed[first:last])) / optimal_steps for seed in steps]
        rate, rate_low, rate_high = rate_interval(rates)
        ratio, ratio_low, ratio_high = interval(ratios, bounds=(0.0, math.inf))  # steps >= 0
        rows.append(
            {
                "episodes": [first + 1, last],
                "success": rate,
                "success_ci95": [rate_low, rate_high],
                "steps_over_optimal": float(ratio),
                "steps_over_optimal_ci95": [float(ratio_low), float(ratio_high)],
            }
        )
    return rows


def bench(
    seeds: int,
    episodes: int,
    *,
    workers: int = 2,
    samples: int = 16,
    optimal_episodes: int = 50,
    refine_rounds: int = 3,
    tasks: Iterable[str] = TASKS,
    task: str = "robot",
    on_learning: Callable[[Learned], None] | None = None,
) -> dict[str, Any]:
    """Run the comparison and the optimal policies on the named task configuration ("robot"
    or "paper"); the results dictionary of ``results.json``. ``on_learning`` gets each
    learning run as it finishes."""
    tasks = list(tasks)
    undone = presets.undone(task)
    started = time.perf_counter()
    runs = [
        LearningRun(name, learner, seed, episodes, undone=undone)
        for name in tasks
        for learner in LEARNERS
        for seed in range(seeds)
    ]
    runs.sort(key=lambda run: (run.task == "turn", run.learner != "qlearning"))  # long first
    epsilon = float(task_params("sspql")["epsilon"])
    best: dict[str, dict[str, Any]] = {}
    plan = optimal_plan(tasks, samples, optimal_episodes, refine_rounds, epsilon, undone, best)
    learned: list[Learned] = []
    learning_time = 0.0

    def keep(done: Learned) -> None:
        nonlocal learning_time
        learned.append(done)
        if on_learning is not None:
            on_learning(done)
        if len(learned) == len(runs):
            learning_time = time.perf_counter() - started

    # The optimal policies' chain beside the learning runs: its stages of a few jobs each
    # would leave a worker idle if run on their own.
    bar = ProgressBar(len(runs) + optimal_jobs(tasks, refine_rounds),
                      "learning and the optimal policy")
    concurrently([Stage(run_learning, runs, keep)], [plan], workers, bar)
    bar.close()
    results: dict[str, Any] = {
        name: {learner: [[] for _ in range(seeds)] for learner in LEARNERS} for name in tasks
    }
    for name in tasks:
        results[name]["success"] = {learner: [[] for _ in range(seeds)] for learner in LEARNERS}
    cpu: dict[str, float] = {}
    for done in learned:
        run = done.run
        results[run.task][run.learner][run.seed] = done.steps
        results[run.task]["success"][run.learner][run.seed] = done.success
        cpu[run.task] = cpu.get(run.task, 0.0) + done.cpu_s
    for name in tasks:
        results[name].update(best[name])

    for name in tasks:
        entry = results[name]
        entry["ratio"] = total_ratio(entry["sspql"], entry["qlearning"])
        entry["steps_per_cpu_second"] = (
            float(np.sum(entry["sspql"]) + np.sum(entry["qlearning"])) / cpu[name]
        )
        entry["windows"] = {}
        for learner in LEARNERS:
            mean, low, high = interval(entry[learner])
            entry[f"{learner}_mean"] = mean.tolist()
            entry[f"{learner}_ci95"] = [low.tolist(), high.tolist()]
            rate, rate_low, rate_high = rate_interval(entry["success"][learner])
            entry[f"{learner}_success_mean"] = rate.tolist()
            entry[f"{learner}_success_ci95"] = [rate_low.tolist(), rate_high.tolist()]
            entry["windows"][learner] = windows(
                entry[learner], entry["success"][learner], entry["optimal"]
            )
    results["ratio"] = {name: results[name]["ratio"] for name in tasks if name != "turn"}
    results["config"] = {
        "task": task,
        "undone": list(undone),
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
    done: list[Learned] = parallel(run_learning, jobs, workers, bar)
    bar.close()
    totals: dict[tuple[str, tuple[tuple[str, Any], ...]], list[int]] = {}
    for learned in done:
        run = learned.run
        key = (run.task, run.overrides if run.learner == "sspql" else ())
        totals.setdefault(key, []).append(int(sum(learned.steps)))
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


@dataclass(frozen=True)
class WholeTaskRun:
    """Whole-task episodes (``sspql inprocess``) of one learner and seed."""

    learner: str
    seed: int
    episodes: int
    max_ticks: int
    undone: tuple[str, ...] = ()


def run_whole_task(run: WholeTaskRun) -> tuple[WholeTaskRun, list[dict[str, Any]]]:
    """The episode reports of ``run``, as ``inprocess.json`` holds them."""
    from sim.inprocess import run as run_episodes

    reports = run_episodes(
        run.episodes,
        run.seed,
        learner=run.learner,
        undone=run.undone,
        max_ticks=run.max_ticks,
        progress=False,
    )
    return run, [asdict(report) for report in reports]


ROLLING = 5
"""Episodes in the rolling window of "episodes to 80% success"."""


def episodes_to_rate(success: list[bool], rate: float = 0.8, window: int = ROLLING) -> int | None:
    """The episode (1-based) at which the rolling success over ``window`` episodes first
    reaches ``rate``; None if it never does."""
    for last in range(window, len(success) + 1):
        if np.mean(success[last - window : last]) >= rate:
            return last
    return None


def whole_task(
    seeds: int, episodes: int, *, workers: int, max_ticks: int, undone: tuple[str, ...] = ()
) -> dict[str, Any]:
    """Whole-task learning curves of SSPQL and Q-learning: success per episode over seeds,
    and per seed the episodes until the rolling success reaches 80%."""
    jobs = [
        WholeTaskRun(learner, seed, episodes, max_ticks, undone)
        for learner in LEARNERS
        for seed in range(seeds)
    ]
    bar = ProgressBar(len(jobs), "whole task")
    done = parallel(run_whole_task, jobs, workers, bar)
    bar.close()
    result: dict[str, Any] = {"seeds": seeds, "episodes": episodes, "max_ticks": max_ticks}
    for learner in LEARNERS:
        runs = sorted((r for r in done if r[0].learner == learner), key=lambda r: r[0].seed)
        success = [[e["success"] for e in reports] for _, reports in runs]
        rate, low, high = rate_interval(success)
        reached = [episodes_to_rate(seed) for seed in success]
        hit = [e for e in reached if e is not None]
        mean, hit_low, hit_high = interval(hit) if hit else (np.nan, np.nan, np.nan)
        result[learner] = {
            "success": success,
            "success_mean": rate.tolist(),
            "success_ci95": [low.tolist(), high.tolist()],
            "episodes": [reports for _, reports in runs],
            "episodes_to_80": reached,
            "episodes_to_80_mean": float(mean),
            "episodes_to_80_ci95": [float(hit_low), float(hit_high)],
            "reached_80": len(hit),
        }
    return result


def task_ablation(
    seeds: int, episodes: int, *, workers: int, task_seeds: int, task_episodes: int,
    max_ticks: int, optimal_steps: dict[str, float],
) -> dict[str, Any]:
    """Each change of the robot's task undone alone, and all of them (the paper's task): the
    learned sub-tasks' late success and steps (the last window of :func:`windows`, steps over
    ``optimal_steps``: the robot's task's optimal policy per sub-task, the yardstick of every
    variant), and the whole task's success with SSPQL."""
    variants = {"robot": (), "paper": presets.undone("paper")}
    variants.update({f"without {name}": (name,) for name in presets.CHANGES})
    seen = shared_runs(variants.values())
    jobs = [
        LearningRun(name, learner, seed, episodes, undone=undone)
        for undone in dict.fromkeys(seen.values())
        for name in TASKS
        for learner in LEARNERS
        for seed in range(seeds)
    ]
    bar = ProgressBar(len(jobs), "task ablation: sub-tasks")
    learned: list[Learned] = parallel(run_learning, jobs, workers, bar)
    bar.close()
    task_jobs = [
        WholeTaskRun("sspql", seed, task_episodes, max_ticks, undone)
        for undone in variants.values()
        for seed in range(task_seeds)
    ]
    bar = ProgressBar(len(task_jobs), "task ablation: whole task")
    whole = parallel(run_whole_task, task_jobs, workers, bar)
    bar.close()
    rows = []
    for variant, undone in variants.items():
        row: dict[str, Any] = {"variant": variant, "undone": list(undone)}
        for name in TASKS:
            for learner in LEARNERS:
                mine = sorted((d for d in learned if d.run.undone == seen[undone]
                               and d.run.task == name and d.run.learner == learner),
                              key=lambda d: d.run.seed)
                steps = [d.steps for d in mine]
                row[f"{name}_{learner}_late_steps"] = float(
                    np.mean([np.mean(seed[-WINDOW:]) for seed in steps])
                )
                late = windows(steps, [d.success for d in mine], optimal_steps[name])[-1]
                row[f"{name}_{learner}_late"] = late
                row[f"{name}_{learner}_late_success"] = late["success"]
        reports = [e for run, episodes_ in whole if run.undone == undone for e in episodes_]
        row["whole_task_success"] = float(np.mean([e["success"] for e in reports]))
        row["whole_task_tick_limit"] = sum(e["ended"] == "tick limit" for e in reports)
        row["whole_task_episodes"] = len(reports)
        rows.append(row)
    return {"seeds": seeds, "episodes": episodes, "task_seeds": task_seeds,
            "task_episodes": task_episodes, "optimal_steps": optimal_steps, "variants": rows}


def shared_runs(variants: Iterable[tuple[str, ...]]) -> dict[tuple[str, ...], tuple[str, ...]]:
    """Per variant (the changes it undoes), the variant whose learning runs it shares: the
    first with the same environment configuration (:func:`sim_config`). The learned
    sub-tasks' environments do not see every change (not the push's), and variants they cannot
    tell apart would only repeat the same runs."""
    first: dict[TaskSimConfig, tuple[str, ...]] = {}
    return {undone: first.setdefault(sim_config(undone), undone) for undone in variants}


STYLES = {
    "sspql": {"color": "tab:red", "linestyle": "-", "marker": "o", "label": "SSPQL"},
    "qlearning": {"color": "tab:blue", "linestyle": "--", "marker": "s", "label": "Q-learning"},
}
"""Line styles of the learners: colour, dash and marker differ, so overlapping lines (and
their prints in grey) are still told apart."""


def _curve(axis: Any, mean: Any, low: Any, high: Any, learner: str) -> None:
    """One learner's mean per episode with its 95% band, episodes numbered from 1."""
    style = STYLES[learner]
    episodes = np.arange(1, len(mean) + 1)
    axis.plot(episodes, mean, markersize=3.5, linewidth=1.4, **style)
    axis.fill_between(episodes, low, high, color=style["color"], alpha=0.15, linewidth=0)


def plot(results: dict[str, Any], path: Path) -> None:
    """Figs. 9-11 side by side, steps (top) and success (bottom) per episode: mean and 95%
    interval per learner and the optimal policy's line; the whole task's success curve in a
    last row when it was run. Legends sit below the panels, off the data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    titles = {
        "approach_a": "approach, configuration a (Fig. 9)",
        "approach_b": "approach, configuration b (Fig. 10)",
        "turn": "turn (Fig. 11)",
    }
    tasks = [task for task in TASKS if task in results]
    whole = results.get("whole_task")
    rows = 3 if whole else 2
    figure, axes = plt.subplots(
        rows, len(tasks), figsize=(5.2 * len(tasks), 3.6 * rows + 0.8), squeeze=False
    )
    for column, task in enumerate(tasks):
        entry = results[task]
        steps_axis, success_axis = axes[0][column], axes[1][column]
        for learner in LEARNERS:
            low, high = entry[f"{learner}_ci95"]
            _curve(steps_axis, entry[f"{learner}_mean"], low, high, learner)
            low, high = entry[f"{learner}_success_ci95"]
            _curve(success_axis, entry[f"{learner}_success_mean"], low, high, learner)
        steps_axis.axhline(entry["optimal"], color="k", linestyle=":", label="optimal policy")
        success_axis.axhline(
            entry["optimal_success"], color="k", linestyle=":", label="optimal policy"
        )
        steps_axis.set_title(f"{titles[task]}\nSSPQL/Q total steps = {entry['ratio']:.2f}")
        steps_axis.set_ylabel("steps per episode")
        success_axis.set_ylabel("success rate")
        success_axis.set_ylim(-0.02, 1.02)
        steps_axis.set_ylim(bottom=0.0)
    if whole:
        for column in range(1, len(tasks)):
            axes[2][column].set_visible(False)
        axis = axes[2][0]
        for learner in LEARNERS:
            low, high = whole[learner]["success_ci95"]
            _curve(axis, whole[learner]["success_mean"], low, high, learner)
        axis.set_title(f"whole task: box truly in the goal ({whole['seeds']} seeds)")
        axis.set_ylabel("success rate")
        axis.set_ylim(-0.02, 1.02)
    for axis in figure.axes:
        if axis.get_visible():
            axis.set_xlabel("episode")
            axis.xaxis.set_major_locator(MaxNLocator(integer=True))
            axis.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    seeds = results["config"]["seeds"]
    task = results["config"].get("task", "robot")
    figure.suptitle(f"{task}'s task: mean and 95% interval over {seeds} seeds")
    figure.tight_layout(rect=(0.0, 0.05, 1.0, 1.0))
    figure.savefig(path, dpi=110)
    plt.close(figure)


def summary(results: dict[str, Any]) -> str:
    """The lines printed at the end: per sub-task the late window's success and steps against
    the optimal policy's, and the SSPQL/Q ratio; the whole task's figures when run."""
    lines = []
    for task in TASKS:
        if task not in results:
            continue
        entry = results[task]
        lines.append(
            f"{task}: SSPQL/Q total steps {entry['ratio']:.3f}; optimal policy "
            f"{entry['optimal']:.1f} steps, success {entry['optimal_success']:.2f} "
            f"(greedy {entry['optimal_greedy']:.1f}, {entry['optimal_greedy_success']:.2f})"
        )
        for learner in LEARNERS:
            last = entry["windows"][learner][-1]
            first, final = last["episodes"]
            low, high = last["success_ci95"]
            ratio_low, ratio_high = last["steps_over_optimal_ci95"]
            lines.append(
                f"  {learner:>9} episodes {first}-{final}: success {last['success']:.2f} "
                f"[{low:.2f}, {high:.2f}], steps {last['steps_over_optimal']:.2f}x optimal "
                f"[{ratio_low:.2f}, {ratio_high:.2f}]"
            )
    whole = results.get("whole_task")
    if whole:
        for learner in LEARNERS:
            entry = whole[learner]
            rates = np.array(entry["success"], dtype=float)
            lines.append(
                f"whole task {learner:>9}: box in goal {rates.mean():.2f} of episodes "
                f"(second half {rates[:, rates.shape[1] // 2 :].mean():.2f}); rolling 80% "
                f"reached by {entry['reached_80']}/{whole['seeds']} seeds, at episode "
                f"{entry['episodes_to_80_mean']:.1f} {_bracket(entry['episodes_to_80_ci95'])}"
            )
    return "\n".join(lines)


def _bracket(pair: list[float]) -> str:
    return f"[{pair[0]:.1f}, {pair[1]:.1f}]"


def main(argv: list[str]) -> int:
    """``sspql bench paper [--seeds N] [--episodes E] [--out DIR] [--task robot|paper]
    [--whole-task] [--ablation]``."""
    parser = argparse.ArgumentParser(prog="sspql bench paper", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds per learner and sub-task")
    parser.add_argument("--episodes", type=int, default=30, help="episodes per seed")
    parser.add_argument("--out", type=Path, default=Path("runs/paper"), help="output directory")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument(
        "--task", default="robot", choices=presets.TASKS, help="the robot's task or the paper's"
    )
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
        "--whole-task",
        action="store_true",
        help="also run whole-task episodes (sspql inprocess) per learner and seed",
    )
    parser.add_argument("--task-seeds", type=int, default=16, help="seeds of --whole-task")
    parser.add_argument("--task-episodes", type=int, default=12, help="episodes of --whole-task")
    parser.add_argument(
        "--max-ticks", type=int, default=30_000, help="control ticks per whole-task episode"
    )
    parser.add_argument(
        "--ablation",
        action="store_true",
        help="also undo each change of the robot's task (task_ablation.json) and vary omega, "
        "kappa, w_ssp and replan (ablation.json)",
    )
    parser.add_argument(
        "--ablation-seeds", type=int, default=6, help="seeds per ablation variant and config"
    )
    parser.add_argument(
        "--ablation-task-seeds", type=int, default=4, help="whole-task seeds per task variant"
    )
    args = parser.parse_args(argv)
    try:
        for name in ("seeds", "episodes", "workers", "samples", "optimal_episodes",
                     "ablation_seeds", "task_seeds", "task_episodes", "max_ticks",
                     "ablation_task_seeds"):
            check_at_least(f"--{name.replace('_', '-')}", getattr(args, name), 1)
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    log = args.out / "learning.jsonl"
    log.unlink(missing_ok=True)  # this run's learning runs only

    def keep(done: Learned) -> None:
        run = done.run
        append_record(log, {"task": run.task, "learner": run.learner, "seed": run.seed,
                            "steps": done.steps, "success": done.success})

    try:
        with worker_pool(args.workers):
            return _run(args, keep)
    except KeyboardInterrupt:
        print(f"\nsspql bench paper: interrupted; {count_records(log)} finished learning runs "
              f"in {log}", file=sys.stderr)
        return 130


def _run(args: argparse.Namespace, keep: Callable[[Learned], None]) -> int:
    """The work of :func:`main` once its options are checked."""
    results = bench(
        args.seeds,
        args.episodes,
        workers=args.workers,
        samples=args.samples,
        optimal_episodes=args.optimal_episodes,
        task=args.task,
        on_learning=keep,
    )
    if args.whole_task:
        results["whole_task"] = whole_task(
            args.task_seeds,
            args.task_episodes,
            workers=args.workers,
            max_ticks=args.max_ticks,
            undone=presets.undone(args.task),
        )
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    plot(results, args.out / "paper.png")
    print(summary(results))
    if args.ablation:
        changes = task_ablation(
            args.ablation_seeds,
            args.episodes,
            workers=args.workers,
            task_seeds=args.ablation_task_seeds,
            task_episodes=args.task_episodes,
            max_ticks=args.max_ticks,
            optimal_steps={name: results[name]["optimal"] for name in TASKS},
        )
        (args.out / "task_ablation.json").write_text(json.dumps(changes, indent=1))
        print(ablation_table(changes))
        table = ablation(args.ablation_seeds, args.episodes, workers=args.workers)
        (args.out / "ablation.json").write_text(json.dumps(table, indent=1))
        for row in table["sspql"]:
            print(
                f"{row['parameter']}={row['value']}: ratio a {row['approach_a']['ratio']:.3f}, "
                f"b {row['approach_b']['ratio']:.3f}"
            )
    print(f"wrote {args.out / 'results.json'} and {args.out / 'paper.png'}")
    return 0


def ablation_table(changes: dict[str, Any]) -> str:
    """The task ablation as a table: per variant and sub-task the late window's success and
    steps over the optimal policy's, each with its 95% interval over seeds, SSPQL's beside
    Q-learning's; the whole task's success with SSPQL."""
    first, last = changes["variants"][0][f"{TASKS[0]}_sspql_late"]["episodes"]
    lines = [f"episodes {first}-{last}, {changes['seeds']} seeds: success [95%], steps over "
             "the optimal policy's [95%]"]
    lines.append(f"{'variant':<24}{'sub-task':<12}{'SSPQL':^36}  {'Q-learning':^36}")
    for row in changes["variants"]:
        for index, name in enumerate(TASKS):
            cells = []
            for learner in LEARNERS:
                late = row[f"{name}_{learner}_late"]
                cells.append(
                    f"{late['success']:.2f} {_bracket2(late['success_ci95'])} "
                    f"{late['steps_over_optimal']:.2f}x "
                    f"{_bracket2(late['steps_over_optimal_ci95'])}"
                )
            variant = row["variant"] if index == 0 else ""
            lines.append(f"{variant:<24}{name:<12}{cells[0]:<36}  {cells[1]:<36}")
        lines.append(f"{'':<24}{'whole task':<12}{row['whole_task_success']:.2f} in goal "
                     f"({row['whole_task_tick_limit']} of {row['whole_task_episodes']} at the "
                     "tick limit)")
    return "\n".join(lines)


def _bracket2(pair: list[float]) -> str:
    return f"[{pair[0]:.2f}, {pair[1]:.2f}]"
