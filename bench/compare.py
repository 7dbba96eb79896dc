"""``sspql bench compare``: every learner on any Discrete Gymnasium env, against ground truth.

For each learner and seed the agent trains with :func:`controller.learning.train` and, every
``--eval-every`` episodes, its greedy policy (eq. 4 with epsilon 0; ties as a uniform mixture,
which is what random tie-breaking does on average) is scored:

- exactly, for envs that publish ``env.unwrapped.P`` (toy-text), as the expected undiscounted
  return within the horizon, by :mod:`bench.ground_truth`, against the optimal score;
- otherwise (e.g. ``sspql/BoxPushApproach-v0``) by greedy rollouts in a separate env copy with
  their own seeded generator (never the agent's), against ``--optimal`` if given.

Measured per run: episodes and environment steps until the greedy score first reaches 95% of
optimal (:func:`bench.ground_truth.target_score`), and from when it stays there to the end of
the run (a noisy learner may touch the target once by luck), the final score, steps per
episode, and the learner's own compute per step (wall time of training minus the env's
``step``/``reset``).
Summaries give the mean and a 95% Student-t interval over seeds. Results: ``DIR/<env>.json``
and ``DIR/<env>.png``, and each run (learner and seed) appended to ``DIR/<env>.runs.jsonl`` as
it finishes, so an interrupted comparison keeps every finished run; ``--report`` then writes
``DIR/REPORT.md`` from every result in DIR (see :mod:`bench.report`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import msgspec
import numpy as np
import numpy.typing as npt

from bench.ground_truth import TabularMDP, optimal_score, policy_score, tabular_mdp, target_score
from bench.stats import interval
from controller.learning import LEARNERS, Agent, learner_config, make_agent, train
from interfaces.options import check_at_least, refuse, writable_dir
from interfaces.runs import append_record, count_records
from sim.progress import ProgressBar

FloatArray = npt.NDArray[np.float64]

TOY_TEXT = ("FrozenLake-v1", "FrozenLake8x8-v1", "Taxi-v4", "CliffWalking-v1")
"""The ground-truth envs of the report."""


class TimedEnv(gym.Wrapper[Any, Any, Any, Any]):
    """Counts the seconds spent inside the env, so the learner's share can be told apart."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self.seconds = 0.0

    def step(self, action: Any) -> Any:
        start = time.perf_counter()
        try:
            return self.env.step(action)
        finally:
            self.seconds += time.perf_counter() - start

    def reset(self, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return self.env.reset(**kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def greedy_distribution(agent: Agent) -> FloatArray:
    """The greedy policy as ``policy[s, a]``: uniform over each state's tied best actions."""
    policy = np.zeros((agent.n_states, agent.n_actions))
    for s in range(agent.n_states):
        values = agent.policy_values(s)
        best = values == values.max()
        policy[s, best] = 1.0 / best.sum()
    return policy


@dataclass
class Scorer:
    """Scores greedy policies: exactly on an MDP, else by seeded rollouts of an env copy."""

    mdp: TabularMDP | None
    env: gym.Env[Any, Any]
    rollouts: int
    max_steps: int | None
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __call__(self, agent: Agent) -> float:
        if self.mdp is not None:
            return policy_score(self.mdp, greedy_distribution(agent))
        total = 0.0
        for _ in range(self.rollouts):
            observation, _ = self.env.reset(seed=int(self.rng.integers(2**31)))
            for step in range(self.max_steps or 10**9):
                values = agent.policy_values(int(observation))
                best = np.flatnonzero(values == values.max())
                observation, reward, terminated, truncated, _ = self.env.step(
                    int(best[self.rng.integers(best.size)])
                )
                total += float(reward)
                if terminated or truncated or step + 1 == self.max_steps:
                    break
        return total / self.rollouts


@dataclass(frozen=True)
class Setting:
    """One comparison: env, budget and the shared evaluation schedule."""

    env_id: str
    env_kwargs: dict[str, Any]
    episodes: int
    seeds: int
    max_steps: int | None
    eval_every: int
    rollouts: int
    optimal: float | None


def make_env(setting: Setting) -> gym.Env[Any, Any]:
    """The env, registering the project's box-pushing envs first when ``sim`` is present."""
    if setting.env_id.startswith("sspql/"):
        import sim  # noqa: F401  (registers sspql/BoxPush*)
    return gym.make(setting.env_id, **setting.env_kwargs)


def run_one(
    setting: Setting, learner: str, params: dict[str, Any], seed: int, progress: ProgressBar
) -> dict[str, Any]:
    """Train one agent with periodic greedy evaluation; the per-run record of the JSON."""
    env = TimedEnv(make_env(setting))
    eval_env = make_env(setting)
    mdp = tabular_mdp(eval_env, setting.max_steps) if hasattr(eval_env.unwrapped, "P") else None
    score = Scorer(
        mdp,
        eval_env,
        setting.rollouts,
        setting.max_steps,
        np.random.default_rng(np.random.SeedSequence([seed, 7])),
    )
    agent = make_agent(learner, _size(env.observation_space), _size(env.action_space),
                       seed=seed, **params)
    episode_steps: list[int] = []
    episode_returns: list[float] = []
    eval_episodes, eval_steps, scores = [0], [0], [score(agent)]
    train_seconds = 0.0
    while agent.episodes < setting.episodes:
        chunk = min(setting.eval_every, setting.episodes - agent.episodes)
        start = time.perf_counter()
        episode_steps += train(
            agent,
            env,
            chunk,
            max_steps=setting.max_steps,
            on_episode=lambda _i, _n, ret: episode_returns.append(ret),
        )
        train_seconds += time.perf_counter() - start
        eval_episodes.append(agent.episodes)
        eval_steps.append(agent.steps)
        scores.append(score(agent))
        progress.update(chunk, f"{learner} seed {seed} score {scores[-1]:.3g}")
    optimum = optimal_score(mdp) if mdp is not None else setting.optimal
    reached, held = _first_reach(scores, optimum), _holds_from(scores, optimum)
    return {
        "seed": seed,
        "eval_episodes": eval_episodes,
        "eval_steps": eval_steps,
        "scores": scores,
        "episode_steps": episode_steps,
        "episode_returns": episode_returns,
        "episodes_to_target": None if reached is None else eval_episodes[reached],
        "steps_to_target": None if reached is None else eval_steps[reached],
        "episodes_to_hold": None if held is None else eval_episodes[held],
        "steps_to_hold": None if held is None else eval_steps[held],
        "final_score": scores[-1],
        "agent_us_per_step": 1e6 * (train_seconds - env.seconds) / max(agent.steps, 1),
        "env_us_per_step": 1e6 * env.seconds / max(agent.steps, 1),
    }


def _size(space: gym.Space[Any]) -> int:
    if not isinstance(space, gym.spaces.Discrete):
        raise ValueError(f"the learners need Discrete spaces, got {space}")
    return int(space.n)


def _first_reach(scores: list[float], optimum: float | None) -> int | None:
    if optimum is None:
        return None
    target = target_score(optimum)
    return next((i for i, value in enumerate(scores) if value >= target - 1e-12), None)


def _holds_from(scores: list[float], optimum: float | None) -> int | None:
    """The first evaluation from which every later one is at or above the target."""
    if optimum is None:
        return None
    target = target_score(optimum)
    below = [i for i, value in enumerate(scores) if value < target - 1e-12]
    start = below[-1] + 1 if below else 0
    return start if start < len(scores) else None


def summarise(runs: list[dict[str, Any]], episodes: int) -> dict[str, Any]:
    """Mean and 95% interval over seeds of each metric (not-reached runs counted apart)."""

    def stat(values: list[float]) -> dict[str, float | None]:
        if not values:
            return {"mean": None, "low": None, "high": None}
        mean, low, high = interval(values)
        return {"mean": float(mean), "low": float(low), "high": float(high)}

    reached = [r for r in runs if r["episodes_to_target"] is not None]
    held = [r for r in runs if r["episodes_to_hold"] is not None]
    return {
        "reached": len(reached),
        "held": len(held),
        "runs": len(runs),
        "episodes_to_target": stat([r["episodes_to_target"] for r in reached]),
        "steps_to_target": stat([r["steps_to_target"] for r in reached]),
        "episodes_to_hold": stat([r["episodes_to_hold"] for r in held]),
        "steps_to_hold": stat([r["steps_to_hold"] for r in held]),
        "final_score": stat([r["final_score"] for r in runs]),
        "total_steps": stat([float(sum(r["episode_steps"])) for r in runs]),
        "agent_us_per_step": stat([r["agent_us_per_step"] for r in runs]),
        "episodes": episodes,
    }


def learner_params(agents: list[str], assignments: list[str]) -> dict[str, dict[str, Any]]:
    """``key=value`` (for every learner that has the key) or ``learner:key=value``."""
    params: dict[str, dict[str, Any]] = {name: {} for name in agents}
    for assignment in assignments:
        target, _, value_text = assignment.partition("=")
        if not value_text:
            raise ValueError(f"--param {assignment!r}: expected key=value or learner:key=value")
        learner, _, key = target.rpartition(":")
        try:
            value = json.loads(value_text)
        except json.JSONDecodeError:
            value = value_text
        names = (
            [learner]
            if learner
            else [n for n in agents if key in LEARNERS[n].config_type.__struct_fields__]
        )
        if not names or (learner and learner not in params):
            raise ValueError(f"--param {assignment!r}: no chosen learner has parameter {key!r}")
        for name in names:
            params[name][key] = value
    for name, chosen in params.items():
        learner_config(name, **chosen)  # fail now, naming the bad parameter
    return params


def check_env(setting: Setting) -> None:
    """``ValueError`` naming ``--env`` unless its env can be made and has Discrete spaces."""
    try:
        probe = make_env(setting)
    except (gym.error.Error, TypeError) as error:  # unknown id, bad keyword arguments
        raise ValueError(f"--env {setting.env_id}: {error}") from None
    try:
        for space in (probe.observation_space, probe.action_space):
            if not isinstance(space, gym.spaces.Discrete):
                raise ValueError(f"--env {setting.env_id}: needs Discrete spaces, has {space}")
    finally:
        probe.close()


def compare(
    setting: Setting,
    agents: list[str],
    params: dict[str, dict[str, Any]],
    on_run: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run every learner on every seed; the JSON document of the comparison. ``on_run`` gets
    each learner's name and run record as the run finishes."""
    check_env(setting)
    probe = make_env(setting)
    mdp = tabular_mdp(probe, setting.max_steps) if hasattr(probe.unwrapped, "P") else None
    optimum = optimal_score(mdp) if mdp is not None else setting.optimal
    progress = ProgressBar(len(agents) * setting.seeds * setting.episodes, f"{setting.env_id}")
    learners: dict[str, Any] = {}
    for name in agents:
        runs = []
        for seed in range(setting.seeds):
            runs.append(run_one(setting, name, params[name], seed, progress))
            if on_run is not None:
                on_run(name, runs[-1])
        learners[name] = {
            "params": params[name],
            "config": msgspec.to_builtins(learner_config(name, **params[name])),
            "runs": runs,
            "summary": summarise(runs, setting.episodes),
        }
    progress.close()
    return {
        "env": setting.env_id,
        "env_kwargs": setting.env_kwargs,
        "episodes": setting.episodes,
        "seeds": list(range(setting.seeds)),
        "max_steps": setting.max_steps,
        "horizon": mdp.horizon if mdp is not None else setting.max_steps,
        "eval_every": setting.eval_every,
        "rollouts": None if mdp is not None else setting.rollouts,
        "ground_truth": "exact DP on env.unwrapped.P"
        if mdp is not None
        else ("given (--optimal)" if setting.optimal is not None else None),
        "optimal": optimum,
        "target": None if optimum is None else target_score(optimum),
        "learners": learners,
    }


def slug(env_id: str, env_kwargs: dict[str, Any]) -> str:
    """A file name for an env and its keyword arguments."""
    extra = "".join(f"_{k}-{v}" for k, v in sorted(env_kwargs.items()))
    return (env_id + extra).replace("/", "_")


def plot(result: dict[str, Any], path: Path) -> None:
    """Greedy score vs episodes and vs env steps, and steps per episode (mean, 95% band)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for name, entry in result["learners"].items():
        runs = entry["runs"]
        episodes = runs[0]["eval_episodes"]
        mean, low, high = interval([r["scores"] for r in runs])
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
    axes[0].legend(fontsize=8)
    figure.suptitle(
        f"{result['env']} {result['env_kwargs'] or ''}: mean and 95% interval "
        f"over {len(result['seeds'])} seeds"
    )
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def summary_lines(result: dict[str, Any]) -> list[str]:
    """One line per learner: the headline numbers, for stdout."""
    lines = [f"{result['env']}: optimal {result['optimal']}, target {result['target']}"]
    for name, entry in result["learners"].items():
        s = entry["summary"]
        lines.append(
            f"  {name:22s} reached {s['reached']}/{s['runs']}"
            f"  episodes {_fmt(s['episodes_to_target'])}  steps {_fmt(s['steps_to_target'])}"
            f"  held {s['held']}/{s['runs']} from {_fmt(s['episodes_to_hold'])} episodes"
            f"  final {_fmt(s['final_score'])}  {_fmt(s['agent_us_per_step'])} us/step"
        )
    return lines


def _fmt(stat: dict[str, float | None]) -> str:
    mean, low, high = stat["mean"], stat["low"], stat["high"]
    if mean is None or low is None or high is None:
        return "-"
    return f"{mean:.4g} [{low:.4g}, {high:.4g}]" if math.isfinite(high - low) else f"{mean:.4g}"


def main(argv: list[str]) -> int:
    """Command line: ``sspql bench compare --env ID --agents a,b --seeds N --out DIR``."""
    parser = argparse.ArgumentParser(
        prog="sspql bench compare",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", help="Gymnasium id (Discrete spaces), e.g. FrozenLake-v1")
    parser.add_argument("--env-kwargs", default="{}", help="JSON keyword arguments for make")
    parser.add_argument(
        "--agents",
        default=",".join(LEARNERS),
        help=f"comma-separated learners (default: all: {','.join(LEARNERS)})",
    )
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="cap on steps per episode (needed for envs without a limit)",
    )
    parser.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="episodes between greedy evaluations (default: episodes / 100)",
    )
    parser.add_argument(
        "--rollouts",
        type=int,
        default=20,
        help="greedy rollouts per evaluation for envs without env.P",
    )
    parser.add_argument(
        "--optimal",
        type=float,
        default=None,
        help="optimal score for envs without env.P (enables the 95%% target)",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        help="learner parameter: key=value (all learners having it) or "
        "learner:key=value; repeatable",
    )
    parser.add_argument(
        "--tag", default="", help="suffix of the result files, to keep variants of one env apart"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench"))
    parser.add_argument(
        "--report",
        action="store_true",
        help="then write OUT/REPORT.md from every result in --out "
        "(alone, without --env: only write it)",
    )
    args = parser.parse_args(argv)
    if args.env is None and not args.report:
        parser.error("give --env (and optionally --report), or --report alone")
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    try:
        unknown = [a for a in agents if a not in LEARNERS]
        if unknown:
            raise ValueError(
                f"--agents: unknown learner {unknown[0]!r}; known: {', '.join(LEARNERS)}"
            )
        params = learner_params(agents, args.param)
        try:
            env_kwargs = json.loads(args.env_kwargs)
        except json.JSONDecodeError as error:
            raise ValueError(f"--env-kwargs: {error}") from None
        for option, value in (("--seeds", args.seeds), ("--episodes", args.episodes),
                              ("--rollouts", args.rollouts), ("--max-steps", args.max_steps),
                              ("--eval-every", args.eval_every)):
            if value is not None:
                check_at_least(option, value, 1)
        setting = Setting(
            args.env or "",
            env_kwargs,
            args.episodes,
            args.seeds,
            args.max_steps,
            args.eval_every or max(1, args.episodes // 100),
            args.rollouts,
            args.optimal,
        )
        if args.env is not None:
            check_env(setting)
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    if args.env is not None:
        name = slug(args.env, env_kwargs) + (f"_{args.tag}" if args.tag else "")
        log = args.out / f"{name}.runs.jsonl"
        log.unlink(missing_ok=True)  # this comparison's runs only

        def keep(learner: str, run: dict[str, Any]) -> None:
            append_record(log, {"learner": learner, **run})

        try:
            result = compare(setting, agents, params, keep)
        except KeyboardInterrupt:
            print(f"\nsspql bench compare: interrupted; {count_records(log)} finished runs in "
                  f"{log}", file=sys.stderr)
            return 130
        result["tag"] = args.tag
        (args.out / f"{name}.json").write_text(json.dumps(result) + "\n")
        plot(result, args.out / f"{name}.png")
        print("\n".join(summary_lines(result)))
        print(f"wrote {args.out / name}.json and .png")
    if args.report:
        from bench.report import write_report

        path = write_report(args.out, args.out / "REPORT.md")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
