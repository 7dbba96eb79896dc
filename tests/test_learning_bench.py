"""The learner benchmarks end to end at a tiny size: compare, planning, report."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import ProcessGroup

from bench import compare, planning
from bench.ground_truth import optimal_score, policy_score, tabular_mdp, target_score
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


def test_greedy_distribution_scores_ties_as_a_mixture() -> None:
    mdp = tabular_mdp(gym.make("FrozenLake-v1"))
    assert mdp is not None
    agent = make_agent("qlearning", 16, 4)  # all ties: the uniform random policy
    uniform = np.full((16, 4), 0.25)
    np.testing.assert_array_equal(compare.greedy_distribution(agent), uniform)
    assert policy_score(mdp, uniform) == pytest.approx(0.0139, abs=1e-4)


def test_compare_planning_and_report(tmp_path: Path) -> None:
    assert compare.main(["--env", "FrozenLake-v1", "--agents", "qlearning,sspql",
                         "--seeds", "2", "--episodes", "6", "--eval-every", "3",
                         "--param", "gamma=0.99", "--param", "sspql:kappa=1.0",
                         "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "FrozenLake-v1.json").read_text())
    assert result["optimal"] == pytest.approx(0.7442, abs=1e-4)
    run = result["learners"]["sspql"]["runs"][0]
    assert run["eval_episodes"] == [0, 3, 6] and len(run["episode_steps"]) == 6
    assert result["learners"]["sspql"]["params"] == {"gamma": 0.99, "kappa": 1.0}
    assert (tmp_path / "FrozenLake-v1.png").stat().st_size > 0
    kept = [json.loads(line) for line in (tmp_path / "FrozenLake-v1.runs.jsonl").open()]
    assert [(r.pop("learner"), r) for r in kept] == [  # each run as it finished
        (name, run) for name in ("qlearning", "sspql") for run in result["learners"][name]["runs"]]
    assert planning.main(["--sizes", "100,400", "--rounds", "1", "--episode", "50",
                          "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "planning.json").read_text())["results"]
    assert {(r["shape"], r["states"]) for r in rows} == {
        (shape, n) for shape in planning.SHAPES for n in (100, 400)}
    assert compare.main(["--report", "--out", str(tmp_path)]) == 0  # into --out, not bench/
    text = (tmp_path / "REPORT.md").read_text()
    assert "## FrozenLake-v1" in text and "## Planning at scale" in text
    assert (tmp_path / "report" / "planning.png").exists()


@pytest.mark.parametrize(("argv", "match"), [
    (["--env", "FrozenLake-v1", "--agents", "sarsa"], "--agents: unknown learner 'sarsa'"),
    (["--env", "FrozenLake-v1", "--param", "bogus=1"], "no chosen learner has parameter"),
    (["--env", "FrozenLake-v1", "--agents", "qlearning", "--param", "gamma=7"], "gamma"),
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
    runs = tmp_path / "FrozenLake-v1.runs.jsonl"
    deadline = time.monotonic() + 60.0
    while not (runs.exists() and runs.read_bytes().count(b"\n") >= 2):
        assert child.poll() is None, child.communicate()[1].decode()
        assert time.monotonic() < deadline, "no runs finished in time"
        time.sleep(0.05)  # polling a file: there is nothing to wait on
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=30)
    assert child.returncode == 130, stderr.decode()
    assert b"Traceback" not in stderr and b"finished runs in" in stderr
    kept = [json.loads(line) for line in runs.read_text().splitlines()]
    assert [r["seed"] for r in kept] == list(range(len(kept))) and len(kept) >= 2
    assert all(len(r["episode_steps"]) == 30 for r in kept)
    assert not (tmp_path / "FrozenLake-v1.json").exists()  # no result claiming to be whole
