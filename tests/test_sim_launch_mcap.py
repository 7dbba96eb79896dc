"""End to end: ``sspql sim --mcap`` writes ``DIR/run.mcap`` while the run goes (an exporter
following the controller's run log), and it says what the run's own records say."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from support.mcap import read_mcap
from support.processes import ROOT

from controller.runlog import RUNLOG_FILE, read_rows

EPISODE_TICKS = 600


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim-mcap")
    result = subprocess.run(
        [sys.executable, "-m", "sspql.cli", "sim", "--out", str(out), "--episodes", "1",
         "--max-episode-ticks", str(EPISODE_TICKS), "--timeout", "90", "--rerun", "off",
         "--mcap"],
        cwd=ROOT, capture_output=True, text=True, timeout=150,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    run = out / "runs" / "001"  # the run's own folder (sspql sim: a numbered one per run)
    assert f"ROS 2 messages in {run / 'run.mcap'}" in result.stdout
    return run


@pytest.mark.slow
def test_the_run_as_it_went_matches_its_records(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    records = [json.loads(line) for line in (run_dir / "episodes.jsonl").read_text().splitlines()]
    types, messages, _ = read_mcap(run_dir / "run.mcap")
    [(_, episode)] = messages["/task/episodes"]
    [record] = records
    assert (episode.episode, episode.scenario, episode.outcome, episode.success) == (
        record["episode"], record["scenario"], record["outcome"], record["success"])
    assert dict(zip(episode.learned, episode.steps.tolist(), strict=True)) == record["steps"]
    assert dict(zip(episode.subtasks, episode.ticks.tolist(), strict=True)) == record["ticks"]
    ticks = summary["ticks"][0]
    assert len(messages["/odom"]) == ticks == sum(record["ticks"].values())
    assert ticks - 1 <= len(messages["/cmd_vel"]) <= ticks
    assert len(messages["/learning/transition"]) == sum(record["steps"].values())
    assert types["/tf_static"] == "tf2_msgs/msg/TFMessage"  # the base's sonar geometry
    rows, report = read_rows(run_dir / RUNLOG_FILE)
    assert report.ended and not report.problem() and len(rows) > ticks


@pytest.mark.slow
def test_exporting_afterwards_gives_the_same_file(run_dir: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "sspql.cli", "export", "mcap", str(run_dir), "--out", str(again)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"wrote {again}: ")
    assert again.read_bytes() == (run_dir / "run.mcap").read_bytes()


def test_an_output_folder_exports_its_latest_run(run_dir: Path, tmp_path: Path) -> None:
    """``sspql export mcap OUT`` as the README gives it: OUT holds numbered runs."""
    again = tmp_path / "latest.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "sspql.cli", "export", "mcap", str(run_dir.parent.parent),
         "--out", str(again)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert again.read_bytes() == (run_dir / "run.mcap").read_bytes()
