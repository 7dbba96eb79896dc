"""``sspql inprocess``: the whole task in one process."""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
from support.processes import ProcessGroup
from support.waiting import wait_for

from controller import outcomes
from controller.outcomes import PUSH_OUTCOMES, push_line
from sim.inprocess import main, run


def test_reports_each_episode() -> None:
    reports = run(2, seed=3, max_ticks=1500, progress=False)
    assert [r.episode for r in reports] == [0, 1]
    assert [r.scenario for r in reports] == ["a", "b"]
    for report in reports:
        assert 0 < report.ticks <= 1500
        assert report.search_ticks > 0  # every episode starts by locating box and goal
        assert report.ended in (outcomes.GOAL, outcomes.BELIEVED, outcomes.LIMIT)
        assert report.success == (report.ended == outcomes.GOAL)


def test_each_push_is_counted_by_its_outcome() -> None:
    reports = run(2, seed=8, max_ticks=8000, progress=False)
    for report in reports:
        assert len(report.push_outcomes) == len(report.pushes)
        assert set(report.push_outcomes) <= set(PUSH_OUTCOMES)
    second = reports[1]  # the box starts 2 m from the goal: the first push is staged
    assert second.success and second.push_outcomes[0] == "staged"
    assert second.push_outcomes[-1] == "in goal"  # the push that got it in ended the episode
    attempts = [o for o in second.push_outcomes if o in ("in goal", "believed", "failed")]
    assert push_line(second.push_outcomes).startswith(f"pushes: 1 of {len(attempts)} attempts")


def test_main_prints_a_table_and_keeps_each_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--episodes", "2", "--seed", "1", "--max-ticks", "400", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "approach(steps)" in capsys.readouterr().out
    first = tmp_path / "runs" / "001"
    data = json.loads((first / "summary.json").read_text())
    assert data["seed"] == 1 and data["ended"] == "finished" and len(data["episodes"]) == 2
    assert {"approach_steps", "turn_steps", "search_ticks", "push_ticks"} <= set(
        data["episodes"][0]
    )
    lines = [json.loads(line) for line in (first / "episodes.jsonl").read_text().splitlines()]
    assert lines == data["episodes"]  # each line as final as the summary's
    assert main([*argv[:-1], str(tmp_path), "--episodes", "1"]) == 0  # a rerun: a new folder
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["001", "002"]
    assert json.loads((first / "summary.json").read_text()) == data  # the first one kept


def test_bad_arguments_exit_with_usage() -> None:
    with pytest.raises(SystemExit):
        main(["--episodes", "x"])
    assert main(["--episodes", "0"]) == 2


def test_the_paper_task_is_selectable(tmp_path: Path) -> None:
    argv = ["--episodes", "1", "--seed", "2", "--max-ticks", "300", "--task", "paper"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "runs" / "001" / "summary.json").read_text())
    assert summary["task"] == "paper"
    with pytest.raises(SystemExit):
        main(["--task", "bogus"])


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stopped_run_keeps_every_finished_episode(
    processes: ProcessGroup, tmp_path: Path, signum: signal.Signals
) -> None:
    child = processes.start(
        "inprocess", "--episodes", "1000", "--max-ticks", "200", "--out", str(tmp_path),
        stderr=subprocess.PIPE,
    )
    records = tmp_path / "runs" / "001" / "episodes.jsonl"
    wait_for(lambda: records.exists() and records.read_bytes().count(b"\n") >= 2, 60.0,
             "two finished episodes", alive=child)
    child.send_signal(signum)
    _, stderr = child.communicate(timeout=30)
    assert child.returncode == 128 + signum, stderr.decode()
    assert b"Traceback" not in stderr
    summary = json.loads((tmp_path / "runs" / "001" / "summary.json").read_text())
    kept = [json.loads(line) for line in records.read_text().splitlines()]
    assert summary["ended"] == "interrupted"
    assert len(kept) >= 2 and summary["episodes"] == kept
    assert [e["episode"] for e in kept] == list(range(len(kept)))
