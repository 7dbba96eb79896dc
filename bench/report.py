"""``REPORT.md`` from benchmark results: tables, plots, and what they say.

Reads every ``sspql bench compare`` result (``DIR/*.json`` with a ``learners`` key) and
``DIR/planning.json`` from ``sspql bench planning``, draws their plots again next to the report
(``report/`` beside it: :func:`plot` here, which ``bench compare`` also uses, and the planning
benchmark's own), and writes the Markdown. Every sentence about the results is computed from
the numbers, and says no more than a table or plot of the same report shows, so a rerun with
other settings rewrites them consistently. Invoked by ``sspql bench compare --report --out DIR``,
which writes ``DIR/REPORT.md``; the repository's ``bench/REPORT.md`` and ``bench/report/`` are
such a report, copied there.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from bench import planning
from bench.ground_truth import discounted_optimal_policy, policy_score, tabular_mdp
from bench.stats import difference, fmt, interval, wilson

LEARNER_NOTES = {
    "qlearning": "Watkins' Q-learning, epsilon-greedy (the paper's baseline)",
    "sspql": "the paper: Q + eq. 5 weight x eq. 3 Vssp from one Dijkstra SSP (eqs. 1-3)",
    "sspql_exact": "SSPQL whose bonus follows the exact SSP policy (value iteration on the "
    "learned model's proper part)",
    "dyna_q": "Dyna-Q: 10 expected model updates of random tried pairs per step",
    "prioritized_sweeping": "prioritized sweeping: up to 10 full backups per step, largest "
    "Bellman error first",
}

Result = dict[str, Any]


def write_report(results_dir: Path, out: Path) -> Path:
    """Write the report from the results in ``results_dir``; returns its path."""
    comparisons = merge_parts(
        (path, data)
        for path in sorted(results_dir.glob("*.json"))
        if "learners" in (data := json.loads(path.read_text()))
    )
    planning_path = results_dir / "planning.json"
    scale = json.loads(planning_path.read_text())["results"] if planning_path.exists() else []
    assets = out.parent / "report"
    assets.mkdir(parents=True, exist_ok=True)
    results = [data for _, data in comparisons]
    lines = _header(results)
    lines += _settings(results)
    lines += _headline(results, "sspql", "qlearning")
    for name, data in comparisons:
        plot(data, assets / f"{name}.png")
        lines += _comparison(data, f"report/{name}.png")
    lines += _variants(results)
    if scale:
        planning.plot(scale, assets / "planning.png")
        lines += _planning(scale)
    lines += _choosing(results, scale)
    out.write_text("\n".join(lines).rstrip() + "\n")
    return out


def summarise(
    runs: list[dict[str, Any]], episodes: int, score_bounds: tuple[float, float] | None = None
) -> dict[str, Any]:
    """Mean and 95% interval over seeds of each metric (not-reached runs counted apart).

    Intervals are clipped to what each figure can be: scores to ``score_bounds`` (the env's
    worst and optimal score), episodes to ``[0, episodes]``, counts to be non-negative. The
    fractions of seeds that reach and that hold the target get Wilson intervals.
    """
    budget = (0.0, float(episodes))
    positive = (0.0, math.inf)

    def stat(values: list[float], bounds: tuple[float, float] | None) -> dict[str, Any]:
        if not values:
            return {"mean": None, "low": None, "high": None, "min": None, "max": None}
        mean, low, high = interval(values, bounds)
        return {
            "mean": float(mean),
            "low": float(low),
            "high": float(high),
            "min": float(min(values)),
            "max": float(max(values)),
        }

    def share(count: int) -> dict[str, float]:
        low, high = wilson(count, len(runs))
        return {"mean": count / len(runs), "low": low, "high": high}

    reached = [r for r in runs if r["episodes_to_target"] is not None]
    held = [r for r in runs if r["episodes_to_hold"] is not None]
    return {
        "reached": len(reached),
        "held": len(held),
        "runs": len(runs),
        "reached_share": share(len(reached)),
        "held_share": share(len(held)),
        "episodes_to_target": stat([r["episodes_to_target"] for r in reached], budget),
        "steps_to_target": stat([r["steps_to_target"] for r in reached], positive),
        "episodes_to_hold": stat([r["episodes_to_hold"] for r in held], budget),
        "steps_to_hold": stat([r["steps_to_hold"] for r in held], positive),
        "final_score": stat([r["final_score"] for r in runs], score_bounds),
        "drift": stat([r["drift"] for r in runs if r["drift"] is not None], None),
        "total_steps": stat([float(sum(r["episode_steps"])) for r in runs], positive),
        "agent_us_per_step": stat([r["agent_us_per_step"] for r in runs], positive),
        "episodes": episodes,
    }


PART = ".part-"
"""``bench compare --part NAME`` writes ``<env>[_tag].part-NAME.json``: one part of a comparison."""

SHARED = (
    "episodes",
    "eval_every",
    "max_steps",
    "horizon",
    "optimal",
    "score_range",
    "final_fraction",
    "alpha_schedule",
    "settings_note",
)
"""What the parts of one comparison must agree on."""

UNSET: dict[str, Any] = {"alpha_schedule": []}
"""What a result written before a key existed meant by it (constant alpha)."""


def merge_parts(comparisons: Iterable[tuple[Path, Result]]) -> list[tuple[str, Result]]:
    """Results named by file stem, with the parts of one comparison (same env, env arguments
    and tag, e.g. one learner or a few seeds per process) merged into one; ``ValueError``
    when parts disagree on the settings or both ran one seed of a learner."""
    groups: dict[str, list[tuple[Path, Result]]] = {}
    for path, data in comparisons:
        groups.setdefault(path.stem.split(PART)[0], []).append((path, data))
    merged = []
    for name, parts in groups.items():
        (first_path, first), others = parts[0], parts[1:]
        learners = dict(first["learners"])
        for path, data in others:
            differ = [
                key
                for key in SHARED
                if data.get(key, UNSET.get(key)) != first.get(key, UNSET.get(key))
            ]
            if differ:
                raise ValueError(
                    f"{path.name} and {first_path.name} are parts of one "
                    f"comparison but differ in {', '.join(differ)}"
                )
            for learner, entry in data["learners"].items():
                learners[learner] = _merge_learner(learners.get(learner), entry, data, path)
        order = list(LEARNER_NOTES)
        ranked = sorted(learners, key=lambda n: order.index(n) if n in order else len(order))
        seeds = sorted({run["seed"] for entry in learners.values() for run in entry["runs"]})
        merged.append(
            (name, {**first, "seeds": seeds, "learners": {n: learners[n] for n in ranked}})
        )
    return merged


def _merge_learner(
    have: dict[str, Any] | None, part: dict[str, Any], data: Result, path: Path
) -> dict[str, Any]:
    """One learner's entry from two parts: their runs together (distinct seeds, the same
    parameters), summarised again."""
    if have is None:
        return part
    if have["params"] != part["params"]:
        raise ValueError(
            f"{path.name} runs {part['params']} where another part runs {have['params']}"
        )
    seeds = {run["seed"] for run in have["runs"]}
    if seeds & {run["seed"] for run in part["runs"]}:
        raise ValueError(f"{path.name} and another part both ran a seed of the same learner")
    runs = sorted([*have["runs"], *part["runs"]], key=lambda run: run["seed"])
    bounds = None if data["score_range"] is None else tuple(data["score_range"])
    return {**have, "runs": runs, "summary": summarise(runs, have["episodes"], bounds)}


def _header(results: list[Result]) -> list[str]:
    learners = sorted(
        {name for d in results for name in d["learners"]}, key=list(LEARNER_NOTES).index
    )
    fractions = sorted({d["final_fraction"] for d in results}) or [0.1]
    last = "/".join(f"{100 * f:g}%" for f in fractions)
    lines = [
        "# Choosing a learner: benchmarks",
        "",
        "Generated by `sspql bench compare --report --out DIR` from the results of "
        "`sspql bench compare` and `sspql bench planning` in DIR; do not edit by hand.",
        "",
        "## Learners",
        "",
        "| learner | what it does |",
        "| --- | --- |",
    ]
    lines += [f"| `{name}` | {LEARNER_NOTES.get(name, '')} |" for name in learners]
    lines += [
        "",
        "## How the comparison is measured",
        "",
        "- Each learner trains with `controller.learning.train`; every few episodes its greedy "
        "policy (eq. 4 with epsilon 0; tied actions as a uniform mixture, which is what random "
        "tie-breaking does on average) is scored.",
        "- Score: the expected undiscounted return within the episode's horizon, computed "
        "exactly by dynamic programming on `env.unwrapped.P` (`bench/ground_truth.py`), for "
        "the toy-text envs; for envs without `P`, the mean return of greedy rollouts.",
        f"- *Final score*: per seed, the mean score of the last {last} of its evaluations "
        "(a learner with a constant step size keeps changing its greedy policy, so one "
        "evaluation is one draw of a noisy sequence); then the mean over seeds. *Seeds' "
        "range* is the lowest and the highest seed's final score. *Drift* is the final "
        "score minus the mean of the same number of evaluations just before them: an "
        "interval containing 0 shows no change the seeds can tell from noise, one above 0 "
        "a learner still improving when the run ended, one below 0 one getting worse.",
        "- Target: 95% of optimal, i.e. within 5% of |optimum| of the optimal score "
        "(`target_score`); *episodes / steps to 95%* is the first evaluation at or above it, "
        "*holds from* the first one after which every evaluation stays there (a noisy "
        "learner can touch the target once by luck); *reached* and *held* count the seeds "
        "that do so within the budget, *held* only those that stay there through at least "
        "the evaluations of their final score (a seed whose last evaluation or two happen "
        "to lie above the target is not counted); episode and step statistics are over "
        "those seeds only.",
        "- *Best at its gamma*: the score of the greedy policy of the optimal discounted Q "
        "for the learners' gamma (value iteration on `env.unwrapped.P`, "
        "`discounted_optimal_policy`): a learner whose Q converges holds this score, so if it "
        "is below the target no learner with that gamma can hold the target, whatever its "
        "step size and budget.",
        "- Intervals: 95% Student-t over seeds, clipped to the range the figure can take: "
        "a score to the env's worst and optimal score (both by dynamic programming, so no "
        "interval claims a score above optimal), episodes to the budget. Counts of seeds "
        "(*reached*, *held*) have 95% Wilson score intervals. A difference between two "
        "learners is the 95% Welch interval of the difference of their means over seeds; "
        "the report calls a difference shown only when that interval excludes 0.",
        "- Budgets and parameters per env: the next section; the learners of an env run "
        "the same parameters except where the table names a learner, and the default ones "
        "(the paper's gamma 0.8, alpha 0.8, epsilon 0.1, w_ssp 1.5) where it lists no change.",
        "- *us/step* is the learner's own compute per environment step (training wall time "
        "minus the time inside the env); wall time grows with the machine's load, and these "
        "runs share 2 cores with other work: compare within a table, by order of magnitude.",
        "",
    ]
    return lines


def _settings(results: list[Result]) -> list[str]:
    """The per-env budgets and parameters of the untagged runs, with their reasons."""
    base = [d for d in results if not d.get("tag")]
    if not base:
        return []
    lines = [
        "## Settings per env",
        "",
        "`bench compare` runs these by default (`ENV_SETTINGS` in `bench/compare.py`); the "
        "parameter variants further down are the measurements behind them. One env: "
        "`sspql bench compare --env ENV --seeds 10 --out DIR` (or one process per learner: "
        "`--agents L --part L`, or per few seeds: `--first-seed S --seeds N --part L-S`), "
        "a variant: `--agents qlearning,sspql --param alpha=0.8 --alpha-schedule none "
        "--tag alpha0.8`; then `sspql bench compare --report --out DIR`. *alpha 0.03 from "
        "episode 1,500* is a step-size schedule (`--alpha-schedule 1500:0.03`): every "
        "learner's alpha from that many episodes on.",
        "",
        "| env | seeds | episodes per run | evaluated every | step cap | parameters | "
        "target | best at its gamma | why |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for data in base:
        target = "-" if data["target"] is None else f"{data['target']:.4g}"
        lines.append(
            f"| {_title(data)} | {_seeds(data)} | {_budgets(data)} | "
            f"{data['eval_every']:,} episodes | {data['max_steps'] or 'env limit'} | "
            f"{_shared_params(data) or 'defaults'} | {target} | {_converged_text(data)} | "
            f"{data['settings_note'] or '-'} |"
        )
    return [*lines, ""]


def converged_scores(data: Result) -> dict[str, float]:
    """Per learner, the score of the optimal discounted policy at its gamma (see
    ``discounted_optimal_policy``): what it holds once its Q converges. Empty for an env
    without exact ground truth."""
    if not str(data.get("ground_truth") or "").startswith("exact DP"):
        return {}
    return {
        name: _converged_score(
            data["env"], json.dumps(data["env_kwargs"]), data["horizon"], entry["config"]["gamma"]
        )
        for name, entry in data["learners"].items()
    }


@functools.cache
def _converged_score(env_id: str, env_kwargs: str, horizon: int, gamma: float) -> float:
    mdp = tabular_mdp(gym.make(env_id, **json.loads(env_kwargs)), horizon)
    assert mdp is not None  # ground truth "exact DP" means the env publishes P
    return policy_score(mdp, discounted_optimal_policy(mdp, gamma))


def _converged_text(data: Result) -> str:
    """``0.8936``, or per learner where their gammas differ; ``-`` without ground truth."""
    scores = converged_scores(data)
    texts = {name: f"{score:.4g}" for name, score in scores.items()}
    if not texts:
        return "-"
    if len(set(texts.values())) == 1:
        return next(iter(texts.values()))
    return "; ".join(f"`{name}`: {text}" for name, text in texts.items())


def _budgets(data: Result) -> str:
    """``20,000`` or ``20,000 (`dyna_q`, `prioritized_sweeping`: 2,000)``."""
    return _per_learner(data, lambda entry: int(entry["episodes"]))


def _seeds(data: Result) -> str:
    """``10`` or ``10 (`sspql_exact`: 5)``: seeds per learner."""
    return _per_learner(data, lambda entry: len(entry["runs"]))


def _per_learner(data: Result, value: Callable[[dict[str, Any]], int]) -> str:
    """The most common ``value`` of the learners, then the learners with other values."""
    counts: dict[int, list[str]] = {}
    for name, entry in data["learners"].items():
        counts.setdefault(value(entry), []).append(name)
    main = max(counts, key=lambda n: (len(counts[n]), n))
    others = [
        f"{', '.join(f'`{n}`' for n in names)}: {count:,}"
        for count, names in sorted(counts.items())
        if count != main
    ]
    return f"{main:,}" + (f" ({'; '.join(others)})" if others else "")


def _headline(results: list[Result], mine: str, other: str) -> list[str]:
    """``mine`` against ``other`` on every untagged env that ran both: the report's summary."""
    rows = [d for d in results if not d.get("tag") and {mine, other} <= set(d["learners"])]
    if not rows:
        return []
    lines = [
        f"## `{mine}` against `{other}`",
        "",
        f"Final score (mean of the last evaluations, then over seeds), the difference "
        f"`{mine}` - `{other}` with its Welch interval, and the episodes to 95% of optimal "
        "(first reached, and from when it holds) over the seeds that got there.",
        "",
        f"| env | optimal | `{mine}` final | `{other}` final | difference | "
        f"`{mine}` episodes to 95% | `{other}` episodes to 95% | `{mine}` holds from | "
        f"`{other}` holds from |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    scores, speeds = [], []
    for data in rows:
        x, y = data["learners"][mine], data["learners"][other]
        a, b = x["summary"], y["summary"]
        delta = _difference(x, y)
        lines.append(
            f"| {_title(data)} | {_optimal(data)} | {fmt(a['final_score'])} | "
            f"{fmt(b['final_score'])} | {fmt(delta) if delta else '-'} | "
            f"{_reach(a, 'target')} | {_reach(b, 'target')} | "
            f"{_reach(a, 'hold')} | {_reach(b, 'hold')} |"
        )
        if delta is not None:
            scores.append(f"{_title(data)}: {_verdict(delta, mine, ('higher', 'lower'))}")
        sooner = _difference(x, y, "episodes_to_target")
        if sooner is not None:
            speeds.append(f"{_title(data)}: {_verdict(sooner, mine, ('later', 'sooner'))}")
    lines.append("")
    if scores:
        lines.append("- Final score: " + "; ".join(scores) + ".")
    if speeds:
        lines.append(
            "- Episodes to 95% of optimal (seeds that reached it): " + "; ".join(speeds) + "."
        )
    return [*lines, ""]


def _difference(
    mine: dict[str, Any], other: dict[str, Any], key: str = "final_score"
) -> dict[str, float] | None:
    """The Welch interval of one learner entry's ``key`` minus another's, over the runs that
    have one (2+ on each side, else None)."""
    a = [r[key] for r in mine["runs"] if r[key] is not None]
    b = [r[key] for r in other["runs"] if r[key] is not None]
    if len(a) < 2 or len(b) < 2:
        return None
    mean, low, high = difference(a, b)
    return {"mean": mean, "low": low, "high": high}


def _verdict(delta: dict[str, float], mine: str, words: tuple[str, str]) -> str:
    """What a difference interval of ``mine`` - the other shows, in words: ``words`` say
    what a positive and a negative difference mean."""
    if delta["low"] > 0:
        return f"`{mine}` {words[0]} by {fmt(delta)}"
    if delta["high"] < 0:
        flipped = {"mean": -delta["mean"], "low": -delta["high"], "high": -delta["low"]}
        return f"`{mine}` {words[1]} by {fmt(flipped)}"
    if delta["low"] == delta["high"]:
        return "the same on every seed"
    return f"no difference shown ({fmt(delta)} contains 0)"


def _reach(summary: dict[str, Any], which: str) -> str:
    """``k/n: mean [low, high]`` episodes for ``which`` = ``target`` (first reached) or ``hold``."""
    count = summary["reached" if which == "target" else "held"]
    episodes = summary["episodes_to_target" if which == "target" else "episodes_to_hold"]
    return f"{count}/{summary['runs']}: {fmt(episodes)}" if count else f"0/{summary['runs']}"


def _optimal(data: Result) -> str:
    return "-" if data["optimal"] is None else f"{data['optimal']:.4g}"


def _title(data: Result) -> str:
    return (
        data["env"]
        + (f" {data['env_kwargs']}" if data["env_kwargs"] else "")
        + (f" ({data['tag']})" if data.get("tag") else "")
    )


def plot(result: dict[str, Any], path: Path) -> None:
    """Greedy score vs episodes and vs env steps, and steps per episode (mean, 95% band;
    the score's band clipped to the env's score range)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bounds = None if result["score_range"] is None else tuple(result["score_range"])
    figure, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for name, entry in result["learners"].items():
        runs = entry["runs"]
        episodes = runs[0]["eval_episodes"]
        mean, low, high = interval([r["scores"] for r in runs], bounds)
        (line,) = axes[0].plot(episodes, mean, label=name)
        axes[0].fill_between(episodes, low, high, color=line.get_color(), alpha=0.12)
        steps = np.mean([r["eval_steps"] for r in runs], axis=0)
        axes[1].plot(steps, mean, color=line.get_color(), label=name)
        per_episode = [r["episode_steps"] for r in runs]
        mean_steps, low_steps, high_steps = interval(per_episode)
        window = max(1, len(mean_steps) // 50)
        smooth = np.convolve(mean_steps, np.ones(window) / window, mode="valid")
        x = np.arange(smooth.size) + window
        axes[2].plot(x, smooth, color=line.get_color(), label=name)
        if window == 1:
            axes[2].fill_between(x, low_steps, high_steps, color=line.get_color(), alpha=0.12)
    for axis in axes[:2]:
        if result["optimal"] is not None:
            axis.axhline(result["optimal"], color="black", linestyle="--", label="optimal")
            axis.axhline(result["target"], color="gray", linestyle=":", label="95% of optimal")
        axis.set_ylabel("greedy score (expected return)")
    if result["optimal"] is not None:  # the first panel zooms on the last 20 gaps to target
        gap = result["optimal"] - result["target"]
        axes[0].set_ylim(result["optimal"] - 20 * gap, result["optimal"] + 2 * gap)
        axes[0].set_title("near the optimum (zoomed)", fontsize=9)
    axes[0].set_xlabel("episodes")
    axes[1].set_xlabel("environment steps")
    axes[1].set_xscale("symlog", linthresh=100)
    axes[1].set_xlim(left=0)
    axes[2].set_xlabel("episode")
    axes[2].set_ylabel("steps per episode (moving mean)")
    axes[0].legend(fontsize=8, loc="lower right")
    figure.suptitle(f"{_title(result)}: mean and 95% interval over {_seeds(result)} seeds")
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def _comparison(data: Result, image: str) -> list[str]:
    shared = _shared_params(data)
    title = _title(data)
    lines = [
        f"## {title}",
        "",
        f"{_seeds(data)} seed{'' if _seeds(data) == '1' else 's'} x {_budgets(data)} episodes"
        + (f", at most {data['max_steps']} steps each" if data["max_steps"] else "")
        + f"; greedy policy scored every {data['eval_every']} episodes, final score over the "
        + f"last {100 * data['final_fraction']:g}% of the evaluations. Ground truth: "
        + f"{data['ground_truth'] or 'none'}"
        + (
            f" (score: mean return of {data['rollouts']} greedy rollouts per evaluation)"
            if data.get("rollouts")
            else ""
        )
        + (
            f"; optimal score {data['optimal']:.4g}, target {data['target']:.4g}"
            if data["optimal"] is not None
            else ""
        )
        + (
            f", worst score {data['score_range'][0]:.4g}"
            if data["optimal"] is not None and data["score_range"] is not None
            else ""
        )
        + (f", best at its gamma {_converged_text(data)}." if converged_scores(data) else ".")
        + (f" Parameters changed from the defaults: {shared}." if shared else ""),
        "",
        "| learner | episodes | reached | episodes to 95% | env steps to 95% | held | holds "
        "from episode | final score | seeds' range | drift | training steps | us/step |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, entry in data["learners"].items():
        s = entry["summary"]
        final = s["final_score"]
        lines.append(
            f"| `{name}` | {entry['episodes']:,} | {_share(s, 'reached')} | "
            f"{fmt(s['episodes_to_target'])} | {fmt(s['steps_to_target'])} | "
            f"{_share(s, 'held')} | {fmt(s['episodes_to_hold'])} | {fmt(final)} | "
            f"{final['min']:.3g} to {final['max']:.3g} | {fmt(s['drift'])} | "
            f"{fmt(s['total_steps'])} | "
            f"{fmt(s['agent_us_per_step'], 2)} |"
        )
    lines += ["", f"![{title}]({image})", ""]
    lines += _findings(data)
    return lines


def _share(summary: dict[str, Any], which: str) -> str:
    """``k/n [low, high]``: a count of seeds with its Wilson interval as a fraction."""
    share = summary[f"{which}_share"]
    return f"{summary[which]}/{summary['runs']} [{share['low']:.2f}, {share['high']:.2f}]"


def _shared_params(data: Result) -> str:
    """The changed parameters: ``k=v`` when every learner that sets ``k`` sets ``v``, else
    the most common value and then the learners with another one in parentheses."""
    values: dict[str, dict[str, list[str]]] = {}
    for name, entry in data["learners"].items():
        for key, value in entry["params"].items():
            values.setdefault(key, {}).setdefault(json.dumps(value), []).append(name)
    texts = []
    for key, by_value in sorted(values.items()):
        main = max(by_value, key=lambda v: (len(by_value[v]), v))
        others = "; ".join(
            f"{', '.join(f'`{n}`' for n in names)}: `{key}={value}`"
            for value, names in sorted(by_value.items())
            if value != main
        )
        texts.append(f"`{key}={main}`" + (f" ({others})" if others else ""))
    schedule = _schedule_text(data)
    return ", ".join([*texts, schedule] if schedule else texts)


def _schedule_text(data: Result) -> str:
    """``alpha 0.03 from episode 3,000, 0.01 from 6,000`` (every learner), or ``""``."""
    steps = data.get("alpha_schedule") or []
    if not steps:
        return ""
    return "alpha " + ", ".join(
        f"{alpha:g} from {'episode ' if i == 0 else ''}{episode:,}"
        for i, (episode, alpha) in enumerate(steps)
    )


def _findings(data: Result) -> list[str]:
    """Sentences computed from one comparison, each about a figure of its table."""
    entries = data["learners"]
    lines = []
    reached = {n: e["summary"] for n, e in entries.items() if e["summary"]["reached"]}
    if data["optimal"] is not None:
        if reached:
            most = max(s["reached"] / s["runs"] for s in reached.values())
            sure = {n: entries[n] for n, s in reached.items() if s["reached"] / s["runs"] == most}
            lines.append(
                "- Fewest episodes to 95% of optimal, of the learners that reached it on "
                + ("every seed" if most == 1 else f"the largest share of seeds ({most:.0%})")
                + ": "
                + _leader(sure, "episodes_to_target", lower=True)
                + "."
            )
        missing = [n for n in entries if n not in reached]
        if missing:
            lines.append(
                "- Never reached it within the budget: "
                + ", ".join(f"`{n}`" for n in missing)
                + "."
            )
    rising = [  # an interval needs two seeds: one seed's drift shows no trend
        n
        for n, e in entries.items()
        if len([r for r in e["runs"] if r["drift"] is not None]) > 1
        and (e["summary"]["drift"]["low"] or 0.0) > 0.0
    ]
    if rising:
        lines.append(
            "- Still improving at the end of the budget (drift interval above 0): "
            + ", ".join(f"`{n}`" for n in rising)
            + "."
        )
    lines.append(f"- Highest mean final score: {_leader(entries, 'final_score', lower=False)}.")
    if "sspql" in entries and "qlearning" in entries:
        ratio = (
            entries["sspql"]["summary"]["total_steps"]["mean"]
            / entries["qlearning"]["summary"]["total_steps"]["mean"]
        )
        lines.append(f"- SSPQL's total training steps are {ratio:.2f}x Q-learning's.")
    cost = {n: e["summary"]["agent_us_per_step"]["mean"] for n, e in entries.items()}
    cheapest = min(cost, key=lambda n: cost[n])
    dearest = max(cost, key=lambda n: cost[n])
    if len(cost) > 1:
        lines.append(
            f"- Compute per step ranges from {cost[cheapest]:.3g} us (`{cheapest}`) to "
            f"{cost[dearest]:.3g} us (`{dearest}`)."
        )
    return [*lines, ""]


def _leader(entries: dict[str, Any], key: str, *, lower: bool) -> str:
    """The learner with the best mean ``key`` (lowest when ``lower``), in words with the
    learners its Welch difference does not tell apart and those with too few seeds to tell
    (fewer than 2 with a value, either side): what the table's figures show, no more."""
    means = {n: e["summary"][key]["mean"] for n, e in entries.items()}
    values = {r[key] for e in entries.values() for r in e["runs"]}
    if len(entries) > 1 and len(values) == 1:
        return f"the same for every learner on every seed ({values.pop():.4g})"
    top = (min if lower else max)(means, key=lambda n: means[n])
    count = len([r for r in entries[top]["runs"] if r[key] is not None])
    text = f"`{top}` ({fmt(entries[top]['summary'][key])}" + (", 1 seed)" if count == 1 else ")")
    level, few = [], []
    for name in entries:
        delta = _difference(entries[name], entries[top], key) if name != top else None
        if name != top and delta is None:
            few.append(name)
        elif delta is not None and delta["low"] <= 0.0 <= delta["high"]:
            level.append(name)
    if level:
        text += "; no difference from it shown for " + ", ".join(f"`{n}`" for n in level)
    if few:
        text += "; too few seeds to tell it from " + ", ".join(f"`{n}`" for n in few)
    return text


def _variants(results: list[Result]) -> list[str]:
    """Tagged runs (parameter variants) against the untagged run of the same env: the
    measurements behind the settings table."""
    untagged = {(d["env"], json.dumps(d["env_kwargs"])): d for d in results if not d.get("tag")}
    rows = []
    for data in results:
        reference = untagged.get((data["env"], json.dumps(data["env_kwargs"])))
        if not data.get("tag") or reference is None:
            continue
        for name, entry in data["learners"].items():
            base = reference["learners"].get(name)
            schedules = [_schedule_text(d) or "constant alpha" for d in (data, reference)]
            if base is None or (entry["params"], entry["episodes"], schedules[0]) == (
                base["params"],
                base["episodes"],
                schedules[1],
            ):
                continue
            changed = ", ".join(
                [
                    f"`{key}={json.dumps(value)}`"
                    for key, value in sorted(entry["params"].items())
                    if base["params"].get(key) != value
                ]
                + ([schedules[0]] if schedules[0] != schedules[1] else [])
            )
            a, b = entry["summary"], base["summary"]
            delta = _difference(entry, base)
            rows.append(
                f"| {data['env']} | `{name}` | {changed or '-'} | "
                f"{_seed_span(entry)} vs {_seed_span(base)} | {entry['episodes']:,} vs "
                f"{base['episodes']:,} | {fmt(a['final_score'])} | {fmt(b['final_score'])} | "
                f"{fmt(delta) if delta else '-'} | {a['final_score']['min']:.3g} to "
                f"{a['final_score']['max']:.3g} | {_reach(a, 'hold')} | {_reach(b, 'hold')} |"
            )
    if not rows:
        return []
    return [
        "## Parameter variants against the settings",
        "",
        "Each tagged run above against the same env's run with the settings of the table, "
        "each over the seeds it ran; *difference* is the variant's final score minus "
        "the settings', with its Welch interval (two or more seeds a side).",
        "",
        "| env | learner | variant | seeds (variant vs settings) | episodes (variant vs "
        "settings) | variant final | settings final | difference | variant seeds' range | "
        "variant holds from | settings hold from |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *rows,
        "",
    ]


def _seed_span(entry: dict[str, Any]) -> str:
    """A learner's seeds: ``0-9``, ``1`` or ``0-2, 5``."""
    seeds = sorted(run["seed"] for run in entry["runs"])
    spans: list[list[int]] = []
    for seed in seeds:
        if spans and seed == spans[-1][1] + 1:
            spans[-1][1] = seed
        else:
            spans.append([seed, seed])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans)


def _planning(results: list[dict[str, Any]]) -> list[str]:
    lines = [
        "## Planning at scale",
        "",
        "`sspql bench planning`: SSPQL's planner (`SSPPlanner`, omega 1, 10 goal states) on "
        "learned models with 4 actions and 1-3 successors per pair (`random`: successors "
        "uniform over all states; `grid`: a torus where actions mostly reach a neighbour). "
        "*Replan* is a replan after an episode of 1000 new observations (what SSPQL pays at "
        "an episode end), *Dijkstra* `scipy.sparse.csgraph.dijkstra` alone on the same graph "
        "with the same arguments, run right after it; medians of 9 rounds, and the ratio is the "
        "median of the per-round ratios (robust to the shared machine's changing load). "
        "*Cold* plans a model the planner has never seen. "
        "Memory is the model's and the graph's arrays; a dense model would need "
        "states x states.",
        "",
        "| model | states | transitions | replan (ms) | Dijkstra (ms) | ratio | cold (ms) | "
        "bytes / transition | dense states^2 x 8 B |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        lines.append(
            f"| {r['shape']} | {r['states']:,} | {r['transitions']:,} | "
            f"{1e3 * r['replan_s']:.2f} | {1e3 * r['dijkstra_s']:.2f} | {r['ratio']:.2f} | "
            f"{1e3 * r['cold_s']:.1f} | "
            f"{r['bytes_per_transition']:.0f} | {_bytes(r['dense_bytes'])} |"
        )
    lines += ["", "![planning](report/planning.png)", ""]
    at = [r for r in results if r["states"] == 100_000]
    for r in at:
        verdict = "meets" if r["ratio"] <= 1.5 else "misses"
        lines.append(
            f"- {r['shape']} model, 10^5 states: replan {r['ratio']:.2f}x bare "
            f"Dijkstra, which {verdict} the 1.5x target."
        )
    return [*lines, ""]


def _bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if n < 1024:
            return f"{n:.0f} {unit}"
        n /= 1024
    return f"{n:.0f} PB"


def _choosing(results: list[Result], scale: list[dict[str, Any]]) -> list[str]:
    """The cross-env summary, every claim computed from the results above."""
    if not results:
        return []
    lines = ["## What this means for choosing a learner", ""]
    base = [d for d in results if not d.get("tag")]
    held = []
    for data in base:
        steady = {
            n: e
            for n, e in data["learners"].items()
            if data["optimal"] is not None and e["summary"]["held"] == e["summary"]["runs"]
        }
        if steady:
            held.append(f"  - {_title(data)}: {_leader(steady, 'episodes_to_hold', lower=True)}.")
    if held:
        lines += [
            "- Holds 95% of optimal from the fewest episodes on, of the learners that hold it "
            "on every seed:",
            *held,
        ]
    costs: dict[str, list[float]] = {}
    for data in base:
        for name, entry in data["learners"].items():
            costs.setdefault(name, []).append(entry["summary"]["agent_us_per_step"]["mean"])
    if costs:
        lines.append(
            "- Compute per step across envs (us, min-max): "
            + "; ".join(f"`{n}` {min(c):.3g}-{max(c):.3g}" for n, c in costs.items())
            + "."
        )
    lines.append(
        "- By construction (the code, not a measurement): SSPQL's bonus plans toward "
        "learned goals, and with the default goal rule (`positive`) a state becomes a goal "
        "only when a step into it ends the episode with a positive reward; CliffWalking "
        'pays -1 on every step, so without `goal_rule="terminal"` (its setting here) SSPQL '
        "would have no goal there and be exactly Q-learning."
    )
    if scale:
        largest = max(scale, key=lambda r: r["states"])
        lines.append(
            f"- Planning scales: a replan of a {largest['states']:,}-state model "
            f"took {1e3 * largest['replan_s']:.0f} ms ({largest['shape']} model), "
            "with memory proportional to the transitions seen."
        )
    return [*lines, ""]
