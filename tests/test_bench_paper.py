"""``sspql bench paper`` at a tiny size: success is recorded beside steps, against the optimal
policy's, per window, and plotted."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from bench import paper
from sim.progress import ProgressBar


def test_turn_bench_records_success_and_windows(tmp_path: Path) -> None:
    results = paper.bench(2, 3, workers=1, samples=1, optimal_episodes=2, refine_rounds=0,
                          tasks=["turn"])
    turn = results["turn"]
    assert set(turn["success"]) == {"sspql", "qlearning"}
    for learner in ("sspql", "qlearning"):
        assert [len(seed) for seed in turn["success"][learner]] == [3, 3]
        assert all(isinstance(ok, bool) for seed in turn["success"][learner] for ok in seed)
        (window,) = turn["windows"][learner]  # 3 episodes: one window
        assert window["episodes"] == [1, 3]
        low, high = window["success_ci95"]
        assert 0.0 <= low <= window["success"] <= high <= 1.0
        assert window["steps_over_optimal"] > 0.0
    assert 0.0 <= turn["optimal_success"] <= 1.0
    assert results["config"]["task"] == "robot"
    paper.plot(results, tmp_path / "paper.png")
    assert (tmp_path / "paper.png").stat().st_size > 10_000
    assert "success" in paper.summary(results)


def test_episodes_to_rate_is_the_first_rolling_window_at_the_rate() -> None:
    assert paper.episodes_to_rate([False, False, True, True, True, True], 0.8, 5) == 6
    assert paper.episodes_to_rate([True] * 5, 0.8, 5) == 5
    assert paper.episodes_to_rate([True, False] * 5, 0.8, 5) is None


def chain(log: list[tuple[str, int]]) -> paper.Plan:
    """Three dependent stages: each next stage's jobs are built from the results before."""
    got: list[int] = []

    def keep(result: int) -> None:
        got.append(result)
        log.append(("plan", result))

    yield [paper.Stage(abs, [-1, -2], keep)]
    yield [paper.Stage(abs, [-10 * sum(got)], keep)]
    yield [paper.Stage(abs, [], keep), paper.Stage(abs, [-(got[-1] + 1)], keep)]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_plans_stages_run_in_order_beside_the_other_jobs(workers: int) -> None:
    """Every job runs once; a plan's next stage starts only with all results of the one before
    (30 = 10 * (1 + 2), then 31); with one worker the plan runs first, then the others."""
    log: list[tuple[str, int]] = []
    others = paper.Stage(abs, list(range(-5, 0)), lambda result: log.append(("other", result)))
    bar = ProgressBar(9, "test", stream=io.StringIO())
    paper.concurrently([others], [chain(log)], workers, bar)
    plan = [result for kind, result in log if kind == "plan"]
    assert sorted(plan[:2]) == [1, 2] and plan[2:] == [30, 31]
    assert sorted(result for kind, result in log if kind == "other") == [1, 2, 3, 4, 5]
    if workers == 1:
        assert [kind for kind, _ in log] == ["plan"] * 4 + ["other"] * 5
    assert bar.count == 9


def test_task_ablation_gives_late_success_and_steps_over_optimal_with_intervals(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """At a tiny size (turn only, two changes): per variant and learner the late window's
    success and steps over the optimal policy's with 95% intervals, in the table too."""
    monkeypatch.setattr(paper, "TASKS", ("turn",))
    kept = {name: paper.presets.CHANGES[name] for name in ("rings", "turn_penalty")}
    monkeypatch.setattr(paper.presets, "CHANGES", kept)
    changes = paper.task_ablation(2, 2, workers=1, task_seeds=1, task_episodes=1, max_ticks=50,
                                  optimal_steps={"turn": 4.0})
    assert [row["variant"] for row in changes["variants"]] == [
        "robot", "paper", "without rings", "without turn_penalty"
    ]
    for row in changes["variants"]:
        for learner in ("sspql", "qlearning"):
            late = row[f"turn_{learner}_late"]
            assert late["episodes"] == [1, 2]
            low, high = late["success_ci95"]
            assert 0.0 <= low <= late["success"] <= high <= 1.0
            assert late["steps_over_optimal"] == pytest.approx(
                row[f"turn_{learner}_late_steps"] / 4.0
            )
        assert row["whole_task_episodes"] == 1
    table = paper.ablation_table(changes)
    assert "without rings" in table and "x [" in table and "whole task" in table


def test_task_ablation_shares_learning_runs_between_variants_the_envs_cannot_tell_apart() -> None:
    from bench.paper import shared_runs, sim_config
    from controller.task import presets

    variants = [(), *((name,) for name in presets.CHANGES)]
    shared = shared_runs(variants)
    for undone in variants:
        assert sim_config(shared[undone]) == sim_config(undone)  # the same environments
    assert shared[("staged_push",)] == shared[("line_up",)] == ()  # the push's: the robot's
    assert shared[("rings",)] == ("rings",)  # a change the envs see runs its own
    assert len(set(shared.values())) < len(variants)


def test_a_windows_steps_interval_never_goes_below_zero() -> None:
    from bench.paper import WINDOW, windows

    steps = [[10] * WINDOW, [200] * WINDOW]  # two seeds far apart: a wide t interval
    row = windows(steps, [[True] * WINDOW] * 2, optimal_steps=10.0)[0]
    low, high = row["steps_over_optimal_ci95"]
    assert row["steps_over_optimal"] == 10.5 and low == 0.0 < 10.5 < high
