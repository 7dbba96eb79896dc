"""The learner benchmarks end to end at a tiny size: compare, planning, report."""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from support.processes import ProcessGroup
from support.waiting import wait_for

from bench import compare, planning, report
from bench.ground_truth import optimal_score, policy_score, score_range, tabular_mdp, target_score
from bench.report import merge_parts, summarise, write_report
from controller.learning import make_agent


def test_ground_truth_matches_the_published_optima() -> None:
    expected = {"FrozenLake-v1": 0.7442, "FrozenLake8x8-v1": 0.9132, "Taxi-v4": 7.93}
    for env_id, optimum in expected.items():
        mdp = tabular_mdp(gym.make(env_id))
        assert mdp is not None and optimal_score(mdp) == pytest.approx(optimum, abs=1e-4)
    cliff = tabular_mdp(gym.make("CliffWalking-v1"), horizon=100)
    assert cliff is not None and optimal_score(cliff) == pytest.approx(-13.0)
    with pytest.raises(ValueError, match="no time limit"):
        tabular_mdp(gym.make("CliffWalking-v1"))
    assert target_score(10.0) == pytest.approx(9.5) and target_score(-13.0) == pytest.approx(
        -13.65)


def test_score_range_spans_the_worst_and_the_optimal_policy() -> None:
    lake = tabular_mdp(gym.make("FrozenLake-v1"))
    assert lake is not None
    assert score_range(lake) == pytest.approx((0.0, 0.7442), abs=1e-4)  # never reach the goal
    taxi = tabular_mdp(gym.make("Taxi-v4"))
    assert taxi is not None  # an illegal pick-up or drop-off (-10) on each of its 200 steps
    assert score_range(taxi) == pytest.approx((-2000.0, 7.93), abs=1e-2)


def test_greedy_distribution_scores_ties_as_a_mixture() -> None:
    mdp = tabular_mdp(gym.make("FrozenLake-v1"))
    assert mdp is not None
    agent = make_agent("qlearning", 16, 4)  # all ties: the uniform random policy
    uniform = np.full((16, 4), 0.25)
    np.testing.assert_array_equal(compare.greedy_distribution(agent), uniform)
    assert policy_score(mdp, uniform) == pytest.approx(0.0139, abs=1e-4)


def test_compare_planning_and_report(tmp_path: Path) -> None:
    assert compare.main(["--env", "FrozenLake-v1", "--agents", "qlearning,sspql",
                         "--seeds", "2", "--episodes", "20", "--eval-every", "2",
                         "--param", "gamma=0.99", "--param", "sspql:kappa=1.0",
                         "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "FrozenLake-v1.json").read_text())
    assert result["optimal"] == pytest.approx(0.7442, abs=1e-4)
    assert result["score_range"] == pytest.approx([0.0, 0.7442], abs=1e-4)
    sspql = result["learners"]["sspql"]
    run = sspql["runs"][0]
    assert run["eval_episodes"] == list(range(0, 21, 2)) and len(run["episode_steps"]) == 20
    assert compare.final_window(len(run["scores"])) == 1  # 10% of 10 evaluations
    assert run["final_score"] == run["scores"][-1] == run["last_score"]
    # the env's settings come first, the command line's win
    assert sspql["params"] == {**_table_params("FrozenLake-v1", "sspql"),
                               "gamma": 0.99, "kappa": 1.0}
    final = sspql["summary"]["final_score"]
    assert 0.0 <= final["low"] <= final["mean"] <= final["high"] <= result["optimal"]
    assert final["min"] == min(r["final_score"] for r in sspql["runs"])
    assert (tmp_path / "FrozenLake-v1.png").stat().st_size > 0
    assert result["complete"] is True and list(tmp_path.glob("*.partial")) == []
    assert planning.main(["--sizes", "100,400", "--rounds", "2", "--episode", "50",
                          "--replan-sizes", "400", "--changes", "1,400",
                          "--out", str(tmp_path)]) == 0
    written = json.loads((tmp_path / "planning.json").read_text())
    rows = written["results"]
    assert {(r["shape"], r["states"]) for r in rows} == {
        (shape, n) for shape in planning.SHAPES for n in (100, 400)}
    replans = {(r["shape"], r["observations"]): r for r in written["replans"]}
    assert set(replans) == {(shape, k) for shape in planning.SHAPES for k in (1, 400)}
    for r in replans.values():  # the bench itself checks each repaired plan against a cold one
        assert r["states"] == 400 and r["rounds"] == 2 and 0 <= r["repairs"] <= 2
        assert 0.0 < r["repair_median_s"] <= r["repair_p90_s"]
        assert 0.0 < r["cold_median_s"] <= r["cold_p90_s"]
    assert all(replans[shape, 400]["repairs"] == 0 for shape in planning.SHAPES)  # too many
    assert compare.main(["--report", "--out", str(tmp_path)]) == 0  # into --out, not bench/
    text = (tmp_path / "REPORT.md").read_text()
    assert "## FrozenLake-v1" in text and "## Planning at scale" in text
    assert "## `sspql` against `qlearning`" in text and "## Settings per env" in text
    assert "- Final score: FrozenLake-v1: " in text  # the difference, in words
    assert "costs final score where the two differ" not in text  # a claim no figure shows
    assert (tmp_path / "report" / "planning.png").exists()


def _table_params(env_id: str, learner: str) -> dict[str, object]:
    return compare.learner_params([learner], [], compare.ENV_SETTINGS[env_id].params)[learner]


def test_final_score_is_the_mean_of_the_last_tenth_of_evaluations() -> None:
    assert [compare.final_window(n) for n in (1, 2, 11, 101, 1001)] == [1, 1, 1, 10, 100]
    runs = [{"episodes_to_target": None, "steps_to_target": None, "episodes_to_hold": None,
             "steps_to_hold": None, "final_score": value, "drift": drift,
             "episode_steps": [3, 4], "agent_us_per_step": 1.0}
            for value, drift in ((0.70, 0.01), (0.74, None), (0.74, 0.03))]
    summary = summarise(runs, 100, (0.0, 0.7442))
    assert summary["final_score"]["high"] == 0.7442 and summary["reached"] == 0
    assert summary["drift"]["mean"] == pytest.approx(0.02)  # over the runs that have one
    assert summary["reached_share"] == pytest.approx({"mean": 0.0, "low": 0.0, "high": 0.5615},
                                                     abs=1e-4)


def test_env_settings_set_defaults_that_the_command_line_overrides(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(compare.ENV_SETTINGS, "FrozenLake-v1", compare.EnvSettings(
        episodes=6, eval_every=3, max_steps=50, params=("gamma=0.8", 'goal_rule="terminal"'),
        why="a test", budgets={"qlearning": 3}, alpha_schedule=((3, 0.5),)))
    assert compare.main(["--env", "FrozenLake-v1", "--agents", "qlearning,sspql", "--seeds", "2",
                         "--param", "sspql:gamma=0.95", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "FrozenLake-v1.json").read_text())
    q, sspql = result["learners"]["qlearning"], result["learners"]["sspql"]
    assert (result["max_steps"], result["eval_every"], result["settings_note"]) == (
        50, 3, "a test")
    assert q["episodes"] == 3 and q["runs"][0]["eval_episodes"] == [0, 3]
    assert sspql["episodes"] == 6 and sspql["runs"][0]["eval_episodes"] == [0, 3, 6]
    assert q["params"] == {"gamma": 0.8}  # goal_rule only for the learners that have it
    assert sspql["params"] == {"gamma": 0.95, "goal_rule": "terminal"}
    text = write_report(tmp_path, tmp_path / "out" / "REPORT.md").read_text()
    assert "| FrozenLake-v1 | 2 | 6 (`qlearning`: 3) | 3 episodes | 50 |" in text
    assert "a test |" in text and result["alpha_schedule"] == [[3, 0.5]]
    assert "`gamma=0.95` (`qlearning`: `gamma=0.8`)" in text  # the learner apart named
    assert ", alpha 0.5 from episode 3 |" in text  # the schedule, with the parameters
    best = report.converged_scores(result)  # each learner's gamma's optimal policy, scored
    mdp = tabular_mdp(gym.make("FrozenLake-v1"), 50)
    assert mdp is not None and best["qlearning"] < best["sspql"] <= optimal_score(mdp)
    assert f"| `qlearning`: {best['qlearning']:.4g}; `sspql`: {best['sspql']:.4g} |" in text
    # --episodes replaces the whole budget; a variant's tag puts it beside the settings' run
    assert compare.main(["--env", "FrozenLake-v1", "--agents", "qlearning", "--seeds", "2",
                         "--episodes", "4", "--param", "alpha=0.5", "--alpha-schedule", "none",
                         "--tag", "alpha0.5", "--out", str(tmp_path)]) == 0
    variant = json.loads((tmp_path / "FrozenLake-v1_alpha0.5.json").read_text())
    assert variant["learners"]["qlearning"]["episodes"] == 4 and variant["eval_every"] == 1
    assert variant["settings_note"] == ""  # the env's reason is not this budget's
    text = write_report(tmp_path, tmp_path / "out" / "REPORT.md").read_text()
    assert "## Parameter variants against the settings" in text
    assert ("| FrozenLake-v1 | `qlearning` | `alpha=0.5`, constant alpha | 0-1 vs 0-1 | "
            "4 vs 3 |") in text


def test_compare_hands_out_its_result_after_every_seed() -> None:
    setting = compare.Setting("FrozenLake-v1", {}, 2, 2, None, 1, 1, None)
    seen: list[dict[str, int]] = []
    result = compare.compare(
        setting, ["qlearning", "sspql"], {"qlearning": {}, "sspql": {}},
        lambda partial: seen.append(
            {n: len(e["runs"]) for n, e in partial["learners"].items()}
            | {"complete": partial["complete"]}))
    assert seen == [{"qlearning": 1, "complete": False}, {"qlearning": 2, "complete": False},
                    {"qlearning": 2, "sspql": 1, "complete": False},
                    {"qlearning": 2, "sspql": 2, "complete": False}]
    assert result["learners"]["sspql"]["summary"]["runs"] == 2 and result["complete"] is True


def test_a_leader_is_named_only_as_far_as_its_seeds_show() -> None:
    def entry(*finals: float) -> dict[str, object]:
        runs = [{"final_score": value} for value in finals]
        return {"runs": runs, "summary": {"final_score": {
            "mean": float(np.mean(finals)), "low": None, "high": None}}}

    entries = {"a": entry(0.70, 0.72, 0.71), "b": entry(0.50, 0.52, 0.51),
               "c": entry(0.69, 0.73), "d": entry(0.9)}
    text = report._leader(entries, "final_score", lower=False)  # d is best on 1 seed only
    assert text == "`d` (0.9, 1 seed); too few seeds to tell it from `a`, `b`, `c`"
    del entries["d"]
    text = report._leader(entries, "final_score", lower=False)
    assert text == "`a` (0.71); no difference from it shown for `c`"  # b is shown lower
    same = {"a": entry(-13.0, -13.0), "b": entry(-13.0)}
    assert report._leader(same, "final_score", lower=True) == (
        "the same for every learner on every seed (-13)")


def test_parts_of_one_comparison_merge_into_one_section(tmp_path: Path) -> None:
    def part(learner: str, name: str, *extra: str) -> None:
        assert compare.main(["--env", "FrozenLake-v1", "--agents", learner, "--part", name,
                             "--seeds", "1", "--episodes", "2", *extra,
                             "--out", str(tmp_path)]) == 0

    def written() -> str:
        return write_report(tmp_path, tmp_path / "out" / "REPORT.md").read_text()

    part("sspql", "b")
    part("qlearning", "a", "--seeds", "2")
    assert sorted(p.name for p in tmp_path.glob("*.json")) == [
        "FrozenLake-v1.part-a.json", "FrozenLake-v1.part-b.json"]
    text = written()
    assert text.count("## FrozenLake-v1") == 1
    assert "2 (`sspql`: 1) seeds x 2 episodes" in text  # seeds per learner
    table = text[text.index("## FrozenLake-v1"):]
    assert table.index("| `qlearning` | 2 |") < table.index("| `sspql` | 2 |")  # known order
    assert (tmp_path / "out" / "report" / "FrozenLake-v1.png").exists()
    part("sspql", "c", "--first-seed", "1")  # split by seed: sspql's seed 1
    assert "2 seeds x 2 episodes" in written()
    [(_, merged)] = merge_parts((p, json.loads(p.read_text())) for p in tmp_path.glob("*.json"))
    sspql = merged["learners"]["sspql"]
    assert [r["seed"] for r in sspql["runs"]] == [0, 1] and sspql["summary"]["runs"] == 2
    part("sspql", "d")  # seed 0 again
    with pytest.raises(ValueError, match="both ran a seed"):
        written()
    (tmp_path / "FrozenLake-v1.part-d.json").unlink()
    part("sspql_exact", "d", "--episodes", "3")
    with pytest.raises(ValueError, match="differ in episodes"):
        written()


@pytest.mark.parametrize(("argv", "match"), [
    (["--env", "FrozenLake-v1", "--agents", "sarsa"], "--agents: unknown learner 'sarsa'"),
    (["--env", "FrozenLake-v1", "--param", "bogus=1"], "no chosen learner has parameter"),
    (["--env", "FrozenLake-v1", "--agents", "qlearning", "--param", "gamma=7"], "gamma"),
    (["--env", "FrozenLake-v1", "--agents", "qlearning", "--param", "goal_rule=terminal"],
     "no chosen learner has parameter 'goal_rule'"),
    (["--env", "FrozenLake-v1", "--episodes", "0"], "must be >= 1"),
    (["--env", "FrozenLake-v1", "--first-seed", "-1"], "--first-seed must be >= 0"),
    (["--env", "NoSuchEnv-v0"], "--env NoSuchEnv-v0: "),
    (["--env", "CartPole-v1"], "--env CartPole-v1: needs Discrete spaces"),
    (["--env", "FrozenLake-v1", "--seeds", "0"], "--seeds must be >= 1"),
])
def test_compare_refuses_bad_arguments(argv: list[str], match: str, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    assert compare.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1, err
    assert list(tmp_path.iterdir()) == []  # refused before any work


@pytest.mark.slow
def test_an_interrupted_comparison_keeps_every_finished_run(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    child = processes.start(
        "bench", "compare", "--env", "FrozenLake-v1", "--agents", "qlearning", "--seeds", "1000",
        "--episodes", "30", "--eval-every", "10", "--out", str(tmp_path), stderr=subprocess.PIPE,
    )
    saved = tmp_path / "FrozenLake-v1.json"

    def finished() -> list[dict[str, object]]:  # replaced atomically: absent or whole
        data = json.loads(saved.read_text()) if saved.exists() else {"learners": {}}
        return list(data["learners"].get("qlearning", {"runs": []})["runs"])

    wait_for(lambda: len(finished()) >= 2, 60.0, "two finished runs", alive=child)
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=30)
    assert child.returncode == 130, stderr.decode()
    assert b"Traceback" not in stderr
    result = json.loads(saved.read_text())
    kept = result["learners"]["qlearning"]
    assert f"{len(kept['runs'])} finished runs kept in {saved}".encode() in stderr
    assert [r["seed"] for r in kept["runs"]] == list(range(len(kept["runs"])))
    assert len(kept["runs"]) >= 2 and kept["summary"]["runs"] == len(kept["runs"])
    assert all(len(r["episode_steps"]) == 30 for r in kept["runs"])
    assert result["complete"] is False  # no result claiming to be whole
