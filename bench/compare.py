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
the run (a noisy learner may touch the target once by luck), the final score (the mean of the
last :data:`FINAL_FRACTION` of the evaluations, since one evaluation of a learner that still
changes its policy is noise), steps per episode, and the learner's own compute per step (wall
time of training minus the env's ``step``/``reset``).
Summaries give the mean and a 95% Student-t interval over seeds, clipped to the range the
figure can take (a score to the env's worst and optimal score, a count of episodes to the
budget); seeds that reach the target are counted with a Wilson interval.

The toy-text envs run by default with the budget and parameters of :data:`ENV_SETTINGS`
(chosen so that every learner converges; ``--episodes``, ``--eval-every``, ``--max-steps`` and
``--param`` override them). Results: ``DIR/<env>.json`` and ``DIR/<env>.png``; the JSON is
replaced (atomically) after every finished seed, with ``"complete": false`` until the last, so
an interrupted or killed comparison keeps every finished run in a readable result.
``--part`` splits one comparison over processes (e.g. one learner, or with ``--first-seed``
a few seeds, each on a shared machine); ``--report`` then writes ``DIR/REPORT.md`` from every
result in DIR, merging the parts (see :mod:`bench.report`).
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

from bench.ground_truth import (
    TabularMDP,
    optimal_score,
    policy_score,
    score_range,
    tabular_mdp,
    target_score,
)
from bench.report import PART, plot, summarise, write_report
from bench.stats import fmt
from controller.learning import LEARNERS, Agent, learner_config, make_agent, train
from runtime.options import check_at_least, refuse, writable_dir
from runtime.runs import write_atomically
from sim.progress import ProgressBar

FloatArray = npt.NDArray[np.float64]

TOY_TEXT = ("FrozenLake-v1", "FrozenLake8x8-v1", "Taxi-v4", "CliffWalking-v1")
"""The ground-truth envs of the report."""

FINAL_FRACTION = 0.1
"""The final score of a run is the mean of its last 10% of evaluations (at least one)."""


AlphaSchedule = tuple[tuple[int, float], ...]
"""``((episode, alpha), ...)``, episodes increasing: from that many finished episodes on, the
learner's ``alpha`` is that value (its configured alpha before the first). A constant step
size leaves Q fluctuating around its fixed point in a stochastic env, with the greedy policy
changing with it; smaller steps late average that out without slowing the early learning."""


@dataclass(frozen=True)
class EnvSettings:
    """The default budget and learner parameters of one env's comparison, and why."""

    episodes: int
    eval_every: int
    max_steps: int | None
    params: tuple[str, ...]
    """``--param`` assignments, applied to every chosen learner that has the key."""
    why: str
    budgets: dict[str, int] = field(default_factory=dict)
    """Learners that run fewer episodes than ``episodes`` (their curves flat long before)."""
    alpha_schedule: AlphaSchedule = ()
    """Step-size steps of every learner (see :data:`AlphaSchedule`); empty: constant alpha."""


GAMMA = "gamma=0.99"
"""The toy-text score is the undiscounted return: with the paper's gamma 0.8 the discounted
optimum is another, riskier policy than the one scored."""

MODEL_BASED_BUDGET = (
    "the model-based learners (expected backups on the learned model) run fewer episodes, "
    "all before the schedule's first step: their curves are flat long before (their "
    "holds-from and drift), and they cost many times the compute per step (us/step)"
)

ENV_SETTINGS: dict[str, EnvSettings] = {
    "FrozenLake-v1": EnvSettings(
        episodes=5000,
        eval_every=15,
        max_steps=None,
        params=(GAMMA, "alpha=0.1"),
        alpha_schedule=((1500, 0.03), (3000, 0.01)),
        budgets={"dyna_q": 1000, "prioritized_sweeping": 1000},
        why="slippery: with a constant alpha each update follows one random slip and the "
        "greedy policy keeps changing (the `alpha0.8` variant, the paper's alpha: no seed "
        "holds the target); alpha 0.1 learns fast, then 0.03 from episode 1,500 and 0.01 "
        "from 3,000 average the slips out, so the greedy policy settles (a drift of about "
        "0; *held*: one `sspql` seed settled below the target, its seeds' range); "
        + MODEL_BASED_BUDGET,
    ),
    "FrozenLake8x8-v1": EnvSettings(
        episodes=10000,
        eval_every=50,
        max_steps=None,
        params=("gamma=0.995", "alpha=0.1"),
        alpha_schedule=((3000, 0.03), (6000, 0.01)),
        budgets={"dyna_q": 3000, "prioritized_sweeping": 3000},
        why="slippery like FrozenLake-v1, and the goal 14 steps away: at gamma 0.99 even the "
        "optimal discounted policy scores below the target (*best at its gamma* of the "
        "`gamma0.99` variant, the previous settings with a constant alpha 0.1: no seed holds "
        "the target), at 0.995 above it; alpha 0.1, then 0.03 from episode 3,000 and 0.01 "
        "from 6,000 is not yet enough: 4 of 5 seeds reach the target, only 1 (`qlearning`) "
        "and 2 (`sspql`) hold it, one `qlearning` seed ends far below (*reached*, *held*, "
        "seeds' range); the `alpha0.003` variant adds a step to 0.003 from episode 8,000 and "
        "holds it on one of the seeds that does not hold it here (one seed run); dyna_q runs "
        "3,000 episodes, all at alpha 0.1 (one seed run: it costs many times the compute "
        "per step, us/step)",
    ),
    "Taxi-v4": EnvSettings(
        episodes=3000,
        eval_every=15,
        max_steps=None,
        params=(GAMMA,),
        why="deterministic moves, so the paper's alpha 0.8 converges; 3,000 episodes, well "
        "past where every learner holds the target",
    ),
    "CliffWalking-v1": EnvSettings(
        episodes=500,
        eval_every=5,
        max_steps=200,
        params=(GAMMA, 'goal_rule="terminal"'),
        why="deterministic, the paper's alpha 0.8; no time limit of its own, so a 200-step "
        "cap (the horizon of its score); every step pays -1, so SSPQL's goal is the terminal "
        "state (`goal_rule`), else it would have none",
    ),
}
"""Per-env defaults of ``bench compare``; each ``why`` names the figures of bench/REPORT.md
that back it."""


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
    note: str = ""
    """Why the budget and parameters are what they are (the env's ``ENV_SETTINGS.why``)."""
    budgets: dict[str, int] = field(default_factory=dict)
    """Per-learner episode budgets in place of ``episodes``."""

    first_seed: int = 0
    """Seeds ``first_seed .. first_seed + seeds - 1`` (parts of one comparison split by seed)."""
    alpha_schedule: AlphaSchedule = ()
    """Every learner's step-size steps (:data:`AlphaSchedule`)."""

    def episodes_of(self, learner: str) -> int:
        """The episode budget of ``learner``."""
        return self.budgets.get(learner, self.episodes)

    def seed_range(self) -> range:
        """The seeds this setting runs."""
        return range(self.first_seed, self.first_seed + self.seeds)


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
    episodes = setting.episodes_of(learner)
    while agent.episodes < episodes:
        chunk = min(setting.eval_every, episodes - agent.episodes)
        end = agent.episodes + chunk
        start = time.perf_counter()
        while agent.episodes < end:  # in pieces where the step-size schedule steps
            alpha, change = scheduled_alpha(setting.alpha_schedule, agent.episodes)
            if alpha is not None:
                agent.config = msgspec.structs.replace(agent.config, alpha=alpha)
            episode_steps += train(
                agent,
                env,
                int(min(end, change)) - agent.episodes,
                max_steps=setting.max_steps,
                on_episode=lambda _i, _n, ret: episode_returns.append(ret),
            )
        train_seconds += time.perf_counter() - start
        eval_episodes.append(agent.episodes)
        eval_steps.append(agent.steps)
        scores.append(score(agent))
        progress.update(chunk, f"{learner} seed {seed} score {scores[-1]:.3g}")
    optimum = optimal_score(mdp) if mdp is not None else setting.optimal
    window = final_window(len(scores))
    reached, held = _first_reach(scores, optimum), holds_from(scores, optimum, window)
    final = float(np.mean(scores[-window:]))
    before = scores[-2 * window : -window] if len(scores) > 2 * window else []
    drift = final - float(np.mean(before)) if before else None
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
        "final_score": final,
        "drift": drift,
        "last_score": scores[-1],
        "agent_us_per_step": 1e6 * (train_seconds - env.seconds) / max(agent.steps, 1),
        "env_us_per_step": 1e6 * env.seconds / max(agent.steps, 1),
    }


def scheduled_alpha(schedule: AlphaSchedule, episodes: int) -> tuple[float | None, float]:
    """The step size after ``episodes`` finished episodes (None: the configured one, before
    the schedule's first step) and the episode count of the schedule's next step (inf if
    none)."""
    alpha = None
    for start, value in schedule:
        if start > episodes:
            return alpha, start
        alpha = value
    return alpha, math.inf


def parse_alpha_schedule(text: str) -> AlphaSchedule:
    """``"3000:0.03,6000:0.01"`` (or ``"none"``: constant alpha), ``ValueError`` naming
    ``--alpha-schedule`` unless episodes increase from 1 and each alpha is in (0, 1]."""
    if text.strip() == "none":
        return ()
    steps = []
    for item in text.split(","):
        episode, _, alpha = item.partition(":")
        try:
            steps.append((int(episode), float(alpha)))
        except ValueError:
            raise ValueError(
                f"--alpha-schedule: {item!r} is not EPISODE:ALPHA (or give 'none')"
            ) from None
    check_alpha_schedule(tuple(steps))
    return tuple(steps)


def check_alpha_schedule(schedule: AlphaSchedule) -> None:
    """``ValueError`` unless the episodes increase from 1 and every alpha is in (0, 1]."""
    episodes = [episode for episode, _ in schedule]
    if episodes and (episodes[0] < 1 or episodes != sorted(set(episodes))):
        raise ValueError(f"--alpha-schedule: episodes must increase from 1, got {episodes}")
    for episode, alpha in schedule:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"--alpha-schedule: alpha must be in (0, 1], got {alpha} at "
                             f"episode {episode}")


def final_window(evaluations: int) -> int:
    """How many of a run's last evaluations make its final score (the first one, of the
    untrained agent, is never among them unless it is the only one).

    The same number of evaluations before them gives the run's *drift*, the final score minus
    their mean: near 0 when the budget let the learner converge, positive while it still learns.
    """
    return max(1, round(FINAL_FRACTION * (evaluations - 1)))


def _size(space: gym.Space[Any]) -> int:
    if not isinstance(space, gym.spaces.Discrete):
        raise ValueError(f"the learners need Discrete spaces, got {space}")
    return int(space.n)


def _first_reach(scores: list[float], optimum: float | None) -> int | None:
    if optimum is None:
        return None
    target = target_score(optimum)
    return next((i for i, value in enumerate(scores) if value >= target - 1e-12), None)


def holds_from(scores: list[float], optimum: float | None, window: int = 1) -> int | None:
    """The first evaluation from which every later one is at or above the target, if at
    least the last ``window`` evaluations (those of the final score) are; else None.

    A learner that keeps changing its greedy policy crosses the target now and then: without
    the window, a seed whose last evaluation or two happened to be above it would count as
    holding it.
    """
    if optimum is None:
        return None
    target = target_score(optimum)
    below = [i for i, value in enumerate(scores) if value < target - 1e-12]
    start = below[-1] + 1 if below else 0
    return start if len(scores) - start >= window else None


def learner_params(
    agents: list[str], assignments: list[str], defaults: tuple[str, ...] = ()
) -> dict[str, dict[str, Any]]:
    """``key=value`` (for every learner that has the key) or ``learner:key=value``.

    ``defaults`` (an env's :data:`ENV_SETTINGS` parameters) come first and set a key only for
    the chosen learners that have it; ``assignments`` (the user's) then override them, and one
    that no chosen learner can take is an error.
    """
    params: dict[str, dict[str, Any]] = {name: {} for name in agents}
    for assignment in (*defaults, *assignments):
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
        if assignment in assignments and (not names or (learner and learner not in params)):
            raise ValueError(f"--param {assignment!r}: no chosen learner has parameter {key!r}")
        for name in names:
            if name in params:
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
    on_seed: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run every learner on every seed; the JSON document of the comparison.

    ``on_seed`` gets the document so far after each finished seed (the learners done, and the
    seeds done of the current one; ``"complete"`` false), so a long run can be saved as it
    goes and stopped at any time with every finished seed kept. The returned document has
    ``"complete"`` true.
    """
    check_env(setting)
    probe = make_env(setting)
    mdp = tabular_mdp(probe, setting.max_steps) if hasattr(probe.unwrapped, "P") else None
    optimum = optimal_score(mdp) if mdp is not None else setting.optimal
    bounds = score_range(mdp) if mdp is not None else None
    if bounds is None and optimum is not None:
        bounds = (-math.inf, optimum)
    total = setting.seeds * sum(setting.episodes_of(name) for name in agents)
    progress = ProgressBar(total, f"{setting.env_id}")
    learners: dict[str, Any] = {}
    result = {
        "env": setting.env_id,
        "env_kwargs": setting.env_kwargs,
        "episodes": setting.episodes,
        "seeds": list(setting.seed_range()),
        "max_steps": setting.max_steps,
        "horizon": mdp.horizon if mdp is not None else setting.max_steps,
        "eval_every": setting.eval_every,
        "rollouts": None if mdp is not None else setting.rollouts,
        "ground_truth": "exact DP on env.unwrapped.P"
        if mdp is not None
        else ("given (--optimal)" if setting.optimal is not None else None),
        "optimal": optimum,
        "target": None if optimum is None else target_score(optimum),
        "score_range": None if bounds is None else [bounds[0], bounds[1]],
        "final_fraction": FINAL_FRACTION,
        "alpha_schedule": [list(step) for step in setting.alpha_schedule],
        "settings_note": setting.note,
        "learners": learners,
        "complete": False,
    }
    for name in agents:
        runs: list[dict[str, Any]] = []
        for seed in setting.seed_range():
            runs.append(run_one(setting, name, params[name], seed, progress))
            learners[name] = {
                "params": params[name],
                "config": msgspec.to_builtins(learner_config(name, **params[name])),
                "runs": runs,
                "episodes": setting.episodes_of(name),
                "summary": summarise(runs, setting.episodes_of(name), bounds),
            }
            if on_seed is not None:
                on_seed(result)
    progress.close()
    result["complete"] = True
    return result


def slug(env_id: str, env_kwargs: dict[str, Any]) -> str:
    """A file name for an env and its keyword arguments."""
    extra = "".join(f"_{k}-{v}" for k, v in sorted(env_kwargs.items()))
    return (env_id + extra).replace("/", "_")


def summary_lines(result: dict[str, Any]) -> list[str]:
    """One line per learner: the headline numbers, for stdout."""
    lines = [f"{result['env']}: optimal {result['optimal']}, target {result['target']}"]
    for name, entry in result["learners"].items():
        s = entry["summary"]
        lines.append(
            f"  {name:22s} reached {s['reached']}/{s['runs']}"
            f"  episodes {fmt(s['episodes_to_target'])}  steps {fmt(s['steps_to_target'])}"
            f"  held {s['held']}/{s['runs']} from {fmt(s['episodes_to_hold'])} episodes"
            f"  final {fmt(s['final_score'])}  {fmt(s['agent_us_per_step'])} us/step"
        )
    return lines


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
    parser.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="run seeds FIRST .. FIRST+SEEDS-1 (with --part: split one comparison by seed)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="training episodes per run (default: the env's ENV_SETTINGS, else 500)",
    )
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="cap on steps per episode (needed for envs without a limit; "
        "default: the env's ENV_SETTINGS)",
    )
    parser.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="episodes between greedy evaluations (default: the env's ENV_SETTINGS, "
        "else episodes / 100)",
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
        "learner:key=value; repeatable; applied after the env's ENV_SETTINGS parameters",
    )
    parser.add_argument(
        "--alpha-schedule",
        default=None,
        help="step-size steps of every learner, EPISODE:ALPHA,... (from that many episodes "
        "on, alpha is ALPHA), or 'none' for a constant alpha (default: the env's "
        "ENV_SETTINGS, else none)",
    )
    parser.add_argument(
        "--tag", default="", help="suffix of the result files, to keep variants of one env apart"
    )
    parser.add_argument(
        "--part",
        default="",
        help="name of this part of one comparison run in several processes (e.g. one "
        "learner each, same settings): the result is DIR/<env>[_tag].part-NAME.json and "
        "the report merges the parts",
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
        try:
            env_kwargs = json.loads(args.env_kwargs)
        except json.JSONDecodeError as error:
            raise ValueError(f"--env-kwargs: {error}") from None
        for option, value in (("--seeds", args.seeds), ("--episodes", args.episodes),
                              ("--rollouts", args.rollouts), ("--max-steps", args.max_steps),
                              ("--eval-every", args.eval_every)):
            if value is not None:
                check_at_least(option, value, 1)
        check_at_least("--first-seed", args.first_seed, 0)
        defaults = None if env_kwargs else ENV_SETTINGS.get(args.env or "")
        params = learner_params(agents, args.param, defaults.params if defaults else ())
        schedule = (
            parse_alpha_schedule(args.alpha_schedule)
            if args.alpha_schedule is not None
            else (defaults.alpha_schedule if defaults else ())
        )
        setting = _setting(args, env_kwargs, defaults, schedule)
        if args.env is not None:
            check_env(setting)
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    if args.env is not None:
        name = (
            slug(args.env, env_kwargs)
            + (f"_{args.tag}" if args.tag else "")
            + (f"{PART}{args.part}" if args.part else "")
        )
        path = args.out / f"{name}.json"
        for stale in (path, path.with_suffix(".png")):
            stale.unlink(missing_ok=True)  # this comparison's results only

        def save(result: dict[str, Any]) -> None:
            write_atomically(path, (json.dumps({**result, "tag": args.tag}) + "\n").encode())

        try:
            result = compare(setting, agents, params, save)
        except KeyboardInterrupt:
            print(f"\nsspql bench compare: interrupted; {saved_runs(path)} finished runs kept "
                  f"in {path}", file=sys.stderr)
            return 130
        result["tag"] = args.tag
        save(result)
        plot(result, args.out / f"{name}.png")
        print("\n".join(summary_lines(result)))
        print(f"wrote {args.out / name}.json and .png")
    if args.report:
        try:
            path = write_report(args.out, args.out / "REPORT.md")
        except ValueError as error:
            return refuse(parser.prog, error)
        print(f"wrote {path}")
    return 0


def saved_runs(path: Path) -> int:
    """How many runs (learners and seeds) the result at ``path`` holds (0 if it is missing)."""
    if not path.exists():
        return 0
    return sum(len(entry["runs"]) for entry in json.loads(path.read_text())["learners"].values())


def _setting(
    args: argparse.Namespace,
    env_kwargs: dict[str, Any],
    defaults: EnvSettings | None,
    alpha_schedule: AlphaSchedule,
) -> Setting:
    """The run's setting: the command line's values, else the env's defaults (ValueError).

    ``--episodes`` replaces the env's whole budget (every learner runs that many, evaluated
    every hundredth unless ``--eval-every`` says otherwise). The env's reason (``why``) is
    kept only for a run with the env's whole budget and step-size schedule.
    """
    budgets: dict[str, int]
    overridden = any(
        v is not None for v in (args.episodes, args.eval_every, args.max_steps, args.alpha_schedule)
    )
    if defaults is not None and args.episodes is None:
        episodes, budgets, every = defaults.episodes, defaults.budgets, defaults.eval_every
    else:
        episodes = 500 if args.episodes is None else args.episodes
        budgets, every = {}, max(1, episodes // 100)
    eval_every = every if args.eval_every is None else args.eval_every
    return Setting(
        args.env,
        env_kwargs,
        episodes,
        args.seeds,
        defaults.max_steps if args.max_steps is None and defaults else args.max_steps,
        eval_every,
        args.rollouts,
        args.optimal,
        defaults.why if defaults and not overridden else "",
        budgets,
        args.first_seed,
        alpha_schedule,
    )


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
