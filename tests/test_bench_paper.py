"""``sspql bench paper`` at a tiny size: success is recorded beside steps, against the optimal
policy's, per window, and plotted."""

from __future__ import annotations

from pathlib import Path

from bench import paper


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
