"""``sspql bench planning``: replanning at scale, next to bare Dijkstra on the same graph.

For each size ``n`` (default 10^3 .. 10^6 states, 4 actions) a learned model is built with 1 to
3 successors per state-action pair (counts 1..9), in one of two shapes:

- ``random``: successors uniform over all states (the issue's random sparse model);
- ``grid``: a square torus where each action mostly moves to its neighbour and sometimes slips
  to another (a robot-like model; neighbours are close in memory, so Dijkstra itself is fast).

The planner (:class:`controller.learning.SSPPlanner`, eq. 1 omega 1, 10 goal states) plans once
cold, then ``--rounds`` times after an "episode" of ``--episode`` observed transitions (90% on
known transitions, 10% new ones), which is what SSPQL's replan at an episode end costs. Beside
it: ``scipy.sparse.csgraph.dijkstra`` alone on the planner's own graph, with the same arguments
(goal set as sources, ``min_only``, predecessors), measured right after each replan. Times
are medians over the rounds; the ratio is the median of the per-round ratios (each replan
against the Dijkstra run just after it), which a shared machine's changing load disturbs
least. Memory: the model's and the graph's arrays, against the
states x states a dense model would need.

Replans against the size of the change (``--changes``, observations per episode): at each size
two planners follow the same model, one repairing its last plan (:mod:`controller.learning.paths`:
the planner's own choice between a repair and a cold plan) and one made to plan cold, timed in
alternating order (ABBA) on the same graph after each episode; their plans must be equal. For
each number of observations: the edges whose cost changed, the replan times (median and p90,
wall and CPU seconds), how many of the replans were repairs and the median fraction of the
graph's slots a repair scanned (up to where it gave up, if it did).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse.csgraph import dijkstra

from controller.learning import SSPPlanner, TransitionModel
from controller.learning.paths import GoalPaths
from runtime.options import refuse, writable_dir
from sim.progress import ProgressBar

N_ACTIONS = 4
N_GOALS = 10
SHAPES = ("random", "grid")


def random_model(n: int, shape: str, rng: np.random.Generator) -> TransitionModel:
    """A learned model of ``n`` states: every pair tried, 1 to 3 successors each."""
    pairs = n * N_ACTIONS
    outcomes = rng.integers(1, 4, size=pairs)
    pair = np.repeat(np.arange(pairs), outcomes)
    state, action = np.divmod(pair, N_ACTIONS)
    return TransitionModel.from_counts(n, N_ACTIONS, state, action,
                                       successors(n, shape, state, action, rng),
                                       rng.integers(1, 10, size=pair.size))


def successors(n: int, shape: str, state: np.ndarray, action: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    """Next states of the given pairs: uniform (``random``) or mostly a neighbour (``grid``)."""
    if shape == "random":
        return rng.integers(0, n, size=state.size)
    side = int(round(np.sqrt(n)))
    moves = np.array([1, -1, side, -side])
    slip = rng.random(state.size) < 0.2
    move = np.where(slip, moves[rng.integers(0, 4, size=state.size)], moves[action])
    return (state + move) % n


def episode(model: TransitionModel, shape: str, steps: int, rng: np.random.Generator) -> None:
    """``steps`` observations: 90% repeat a known transition, 10% are new ones."""
    n = model.n_states
    rows = model.rows()
    known = rng.integers(0, rows.state.size, size=steps)
    new = rng.random(steps) < 0.1
    state = np.where(new, rng.integers(0, n, size=steps), rows.state[known])
    action = np.where(new, rng.integers(0, N_ACTIONS, size=steps), rows.action[known])
    fresh = successors(n, shape, state, action, rng)
    target = np.where(new, fresh, rows.next_state[known])
    for s, a, s2 in zip(state.tolist(), action.tolist(), target.tolist(), strict=True):
        model.observe(s, a, s2)


def measure(n: int, shape: str, rounds: int, episode_steps: int, seed: int) -> dict[str, Any]:
    """Cold plan, warm replans and bare Dijkstra for one model size and shape."""
    rng = np.random.default_rng([seed, n, SHAPES.index(shape)])
    model = random_model(n, shape, rng)
    goals = rng.choice(n, size=min(N_GOALS, n), replace=False)
    planner = SSPPlanner(n, N_ACTIONS, omega=1.0, action_costs=np.ones(N_ACTIONS))
    start = time.perf_counter()
    plan = planner.plan(model, goals)
    cold = time.perf_counter() - start
    warm, bare = [], []
    for _ in range(rounds):
        episode(model, shape, episode_steps, rng)
        start = time.perf_counter()
        plan = planner.plan(model, goals)
        warm.append(time.perf_counter() - start)
        graph = planner.graph.compact_matrix()
        start = time.perf_counter()
        dijkstra(graph, directed=True, indices=goals, min_only=True, return_predecessors=True)
        bare.append(time.perf_counter() - start)
    reachable = int(np.isfinite(plan.costs).sum())
    return {
        "states": n,
        "shape": shape,
        "transitions": model.n_transitions,
        "edges": planner.graph.n_edges,
        "reachable": reachable,
        "cold_s": cold,
        "replan_s": statistics.median(warm),
        "dijkstra_s": statistics.median(bare),
        "ratio": statistics.median(w / b for w, b in zip(warm, bare, strict=True)),
        "replan_min_s": min(warm),
        "dijkstra_min_s": min(bare),
        "model_bytes": model.nbytes,
        "graph_bytes": planner.graph.nbytes,
        "bytes_per_transition": (model.nbytes + planner.graph.nbytes) / model.n_transitions,
        "dense_bytes": 8 * n * n,
    }


def replans(n: int, shape: str, changes: list[int], rounds: int, seed: int) -> list[dict[str, Any]]:
    """Repairing and cold replans after episodes of each size in ``changes`` (observations)."""
    rng = np.random.default_rng([seed, n, SHAPES.index(shape), 1])
    model = random_model(n, shape, rng)
    goals = rng.choice(n, size=min(N_GOALS, n), replace=False)
    planners = [SSPPlanner(n, N_ACTIONS, omega=1.0, action_costs=np.ones(N_ACTIONS))
                for _ in range(2)]  # [repairing, cold]
    for planner in planners:
        planner.plan(model, goals)
    rows = []
    for steps in changes:
        times: dict[str, list[float]] = {f"{kind}{clock}": [] for kind in ("repair", "cold")
                                         for clock in ("", "_cpu")}
        edges, scanned, repaired = [], [], 0
        for i in range(rounds):
            episode(model, shape, steps, rng)
            plans = []
            for which in (0, 1) if i % 2 == 0 else (1, 0):  # ABBA: load drifts hit both
                planner = planners[which]
                if which == 1:
                    planner.paths = GoalPaths(n)  # no last plan to repair: a cold plan
                wall, cpu = time.perf_counter(), time.process_time()
                plans.append(planner.plan(model, goals))
                kind = ("repair", "cold")[which]
                times[kind].append(time.perf_counter() - wall)
                times[f"{kind}_cpu"].append(time.process_time() - cpu)
            first, second = (plan.to_arrays() for plan in plans)
            if not all(np.array_equal(first[k], second[k]) for k in first):
                raise AssertionError("a repaired plan differs from the cold plan")
            edges.append(planners[0].graph.last_changes.source.size)
            scanned.append(planners[0].paths.scanned / planners[0].graph.reversed_matrix().nnz)
            repaired += planners[0].paths.incremental
        row: dict[str, Any] = {"states": n, "shape": shape, "observations": steps,
                               "changed_edges": int(statistics.median(edges)),
                               "repairs": repaired, "rounds": rounds,
                               "scanned_fraction": statistics.median(scanned)}
        for key, values in times.items():
            row[f"{key}_median_s"] = statistics.median(values)
            row[f"{key}_p90_s"] = float(np.percentile(values, 90))
        row["speedup_cpu"] = statistics.median(
            c / max(r, 1e-9) for c, r in zip(times["cold_cpu"], times["repair_cpu"], strict=True))
        rows.append(row)
    return rows


def plot(results: list[dict[str, Any]], path: Path) -> None:
    """Replan, cold plan and bare Dijkstra time against the number of states, per shape."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for axis, shape in zip(axes, SHAPES, strict=True):
        rows = [r for r in results if r["shape"] == shape]
        if not rows:
            continue
        states = [r["states"] for r in rows]
        for key, label in (("replan_s", "replan after an episode"), ("cold_s", "cold plan"),
                           ("dijkstra_s", "bare scipy dijkstra")):
            axis.plot(states, [r[key] for r in rows], marker="o", label=label)
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel("states (4 actions, 1-3 successors each)")
        axis.set_ylabel("seconds")
        axis.set_title(f"{shape} model")
        axis.grid(True, which="both", alpha=0.3)
        axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def main(argv: list[str]) -> int:
    """Command line: ``sspql bench planning --out DIR [--sizes 1000,...]``."""
    parser = argparse.ArgumentParser(prog="sspql bench planning",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="1000,10000,100000,1000000",
                        help="comma-separated numbers of states")
    parser.add_argument("--shapes", default=",".join(SHAPES))
    parser.add_argument("--rounds", type=int, default=9, help="replans measured per size")
    parser.add_argument("--episode", type=int, default=1000,
                        help="observations between two replans")
    parser.add_argument("--changes", default="1,10,100,1000,10000",
                        help="observations per episode for the repair-against-cold replans "
                             "(empty: skip them)")
    parser.add_argument("--replan-sizes", default="10000,100000,1000000",
                        help="numbers of states for the repair-against-cold replans")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/bench"))
    args = parser.parse_args(argv)
    try:
        sizes, replan_sizes, changes = (
            [int(x) for x in text.split(",") if x]
            for text in (args.sizes, args.replan_sizes, args.changes))
    except ValueError:
        parser.error("--sizes, --replan-sizes and --changes are comma-separated integers")
    shapes = [x for x in args.shapes.split(",") if x]
    if (any(x not in SHAPES for x in shapes) or any(n < N_GOALS for n in sizes + replan_sizes)
            or any(k < 1 for k in changes) or args.rounds < 1):
        parser.error(f"shapes are {SHAPES}; sizes must be >= {N_GOALS}; changes and rounds "
                     ">= 1")
    try:
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    sweeps = len(replan_sizes) if changes else 0
    progress = ProgressBar((len(sizes) + sweeps) * len(shapes), "planning")
    results, repairs = [], []
    for shape in shapes:
        for n in sizes:
            progress.update(0, f"{shape} {n} states")
            results.append(measure(n, shape, args.rounds, args.episode, args.seed))
            progress.update(1)
        for n in replan_sizes[:sweeps]:
            progress.update(0, f"{shape} {n} states, repair against cold")
            repairs += replans(n, shape, changes, args.rounds, args.seed)
            progress.update(1)
    progress.close()
    (args.out / "planning.json").write_text(
        json.dumps({"results": results, "replans": repairs}, indent=1) + "\n")
    plot(results, args.out / "planning.png")
    for r in results:
        print(f"{r['shape']:6s} {r['states']:>8d} states {r['transitions']:>9d} transitions: "
              f"replan {1e3 * r['replan_s']:8.2f} ms, bare dijkstra {1e3 * r['dijkstra_s']:8.2f}"
              f" ms, ratio {r['ratio']:.2f}, "
              f"cold {1e3 * r['cold_s']:8.1f} ms, "
              f"{r['bytes_per_transition']:.0f} B/transition")
    if repairs:
        print("replan after an episode of k observations, repairing the last plan against "
              "a cold plan (ms, median / p90 wall, median CPU):")
    for r in repairs:
        print(f"{r['shape']:6s} {r['states']:>8d} states k={r['observations']:<6d} "
              f"{r['changed_edges']:>6d} changed edges, {r['repairs']}/{r['rounds']} repaired: "
              f"repair {1e3 * r['repair_median_s']:8.2f} / {1e3 * r['repair_p90_s']:8.2f} / "
              f"{1e3 * r['repair_cpu_median_s']:8.2f}, cold {1e3 * r['cold_median_s']:8.2f} / "
              f"{1e3 * r['cold_p90_s']:8.2f} / {1e3 * r['cold_cpu_median_s']:8.2f}, "
              f"cold/repair CPU {r['speedup_cpu']:.1f}x")
    print(f"wrote {args.out / 'planning.json'} and planning.png")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
