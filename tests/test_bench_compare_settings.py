"""``bench compare``'s per-env settings: what "held" means, and a gamma that can hold the target."""

from __future__ import annotations

import io
import math

import gymnasium as gym
import pytest

from bench import compare
from bench.ground_truth import (
    discounted_optimal_policy,
    optimal_score,
    policy_score,
    tabular_mdp,
    target_score,
)
from controller.learning import LEARNERS, Agent, learner_config
from sim.progress import ProgressBar


def test_a_seed_holds_the_target_only_through_its_final_evaluations() -> None:
    scores = [0.0, 1.0, 0.0, 1.0, 1.0]  # optimum 1, target 0.95
    assert compare.holds_from(scores, 1.0, window=2) == 3
    assert compare.holds_from(scores, 1.0, window=3) is None  # above it in the last two only
    assert compare.holds_from([1.0, 1.0, 1.0], 1.0, window=3) == 0
    assert compare.holds_from([1.0, 1.0, 0.9], 1.0) is None  # the last one is below
    assert compare.holds_from([-13.0, -13.6], -13.0, window=2) == 0  # a cost: within 5%
    assert compare.holds_from([1.0], None) is None  # no optimum, no target


@pytest.mark.parametrize("env_id", compare.TOY_TEXT)
def test_every_env_gamma_lets_a_converged_learner_hold_the_target(env_id: str) -> None:
    settings = compare.ENV_SETTINGS[env_id]
    mdp = tabular_mdp(gym.make(env_id), settings.max_steps)
    assert mdp is not None
    target = target_score(optimal_score(mdp))
    for name, params in compare.learner_params(list(LEARNERS), [], settings.params).items():
        gamma = learner_config(name, **params).gamma
        assert policy_score(mdp, discounted_optimal_policy(mdp, gamma)) >= target, name


def test_gamma_099_cannot_hold_the_target_on_frozenlake8x8() -> None:
    mdp = tabular_mdp(gym.make("FrozenLake8x8-v1"))
    assert mdp is not None
    target = target_score(optimal_score(mdp))  # 0.8676
    below = policy_score(mdp, discounted_optimal_policy(mdp, 0.99))
    above = policy_score(mdp, discounted_optimal_policy(mdp, 0.995))
    assert below == pytest.approx(0.8630, abs=1e-4) and below < target
    assert above == pytest.approx(0.8936, abs=1e-4) and above > target
    with pytest.raises(ValueError, match="gamma"):
        discounted_optimal_policy(mdp, 1.0)  # no discount: no fixed point to iterate to


def test_an_alpha_schedule_steps_every_learner_between_evaluations(
        monkeypatch: pytest.MonkeyPatch) -> None:
    schedule = ((3, 0.5), (6, 0.1))
    assert compare.scheduled_alpha((), 5) == (None, math.inf)
    assert [compare.scheduled_alpha(schedule, e) for e in (0, 2, 3, 5, 6, 9)] == [
        (None, 3), (None, 3), (0.5, 6), (0.5, 6), (0.1, math.inf), (0.1, math.inf)]
    calls: list[tuple[int, float, int]] = []

    def train(agent: Agent, env: object, episodes: int, **kwargs: object) -> list[int]:
        calls.append((agent.episodes, agent.config.alpha, episodes))
        return real_train(agent, env, episodes, **kwargs)  # type: ignore[arg-type]

    real_train = compare.train
    monkeypatch.setattr(compare, "train", train)
    setting = compare.Setting("FrozenLake-v1", {}, 8, 1, None, 2, 1, None,
                              alpha_schedule=schedule)
    for learner in ("qlearning", "dyna_q"):
        calls.clear()
        run = compare.run_one(setting, learner, {}, 0, ProgressBar(8, "test", stream=io.StringIO()))
        assert calls == [(0, 0.8, 2), (2, 0.8, 1), (3, 0.5, 1), (4, 0.5, 2), (6, 0.1, 2)]
        assert run["eval_episodes"] == [0, 2, 4, 6, 8]  # no extra evaluation at a step


@pytest.mark.parametrize(("text", "match"), [
    ("6:0.1,3:0.5", "must increase"), ("0:0.5", "must increase"), ("3:0", r"\(0, 1\]"),
    ("3", "EPISODE:ALPHA")])
def test_a_bad_alpha_schedule_is_refused(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        compare.parse_alpha_schedule(text)
    assert compare.parse_alpha_schedule("3:0.5,6:0.1") == ((3, 0.5), (6, 0.1))
    assert compare.parse_alpha_schedule("none") == ()
