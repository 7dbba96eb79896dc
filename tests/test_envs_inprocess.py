"""``sspql inprocess``: the whole task in one process."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim.inprocess import OUTCOMES, main, run


def test_reports_each_episode() -> None:
    reports = run(2, seed=3, max_ticks=1500, progress=False)
    assert [r.episode for r in reports] == [0, 1]
    assert [r.scenario for r in reports] == ["a", "b"]
    for report in reports:
        assert 0 < report.ticks <= 1500
        assert report.search_ticks > 0  # every episode starts by locating box and goal
        assert report.ended in OUTCOMES
        assert report.success == (report.ended == "in goal")


def test_main_prints_a_table_and_writes_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--episodes", "1", "--seed", "1", "--max-ticks", "400", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert "approach(steps)" in capsys.readouterr().out
    data = json.loads((tmp_path / "inprocess.json").read_text())
    assert data["seed"] == 1 and len(data["episodes"]) == 1
    assert {"approach_steps", "turn_steps", "search_ticks", "push_ticks"} <= set(
        data["episodes"][0]
    )


def test_bad_arguments_exit_with_usage() -> None:
    with pytest.raises(SystemExit):
        main(["--episodes", "0"])


def test_the_paper_task_is_selectable(tmp_path: Path) -> None:
    argv = ["--episodes", "1", "--seed", "2", "--max-ticks", "300", "--task", "paper"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "inprocess.json").read_text())["task"] == "paper"
    with pytest.raises(SystemExit):
        main(["--task", "bogus"])
