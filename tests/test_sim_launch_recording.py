"""End to end: a short ``sspql sim`` (controller and simulated base as two processes) writes
one recording, ``DIR/runs/001/recording.rrd``, that rerun accepts and that holds both
processes' data.

Episodes here are too short for an approach episode to end (its step limit is 500), so the
per-sub-task-episode series (``learning/steps/...``, the graph, the Q tables) are checked by
``test_controller_recorder`` with short limits; here the per-task-episode ones are."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from rerun.chunk import RrdReader
from support.processes import ROOT

from runtime.recording.contents import EntityInfo, summarise, timeline_values
from runtime.recording.names import APP_ID
from runtime.recording.parts import rerun_cli

EPISODES = 2
EPISODE_TICKS = 400


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    result = subprocess.run(
        [sys.executable, "-m", "sspql.cli", "sim", "--out", str(out), "--episodes",
         str(EPISODES), "--max-episode-ticks", str(EPISODE_TICKS), "--timeout", "90",
         "--recording-id", "e2e-run"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return out / "runs" / "001"


@pytest.fixture(scope="module")
def contents(run_dir: Path) -> dict[str, EntityInfo]:
    return summarise(run_dir / "recording.rrd")


@pytest.mark.slow
def test_one_merged_recording_rerun_accepts(run_dir: Path) -> None:
    assert sorted(p.name for p in run_dir.glob("*.rrd")) == ["recording.rrd"]
    tool = rerun_cli()
    assert tool is not None
    verify = subprocess.run([tool, "rrd", "verify", str(run_dir / "recording.rrd")],
                            capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    stores = RrdReader(str(run_dir / "recording.rrd")).recordings()
    assert [(s.application_id, s.recording_id) for s in stores] == [(APP_ID, "e2e-run")]


@pytest.mark.slow
def test_both_processes_in_it(contents: dict[str, EntityInfo]) -> None:
    ticks = EPISODES * EPISODE_TICKS
    assert contents["/world/truth/robot"].rows >= ticks  # the simulator's
    assert contents["/world/truth/robot"].timelines == {"sim_time"}
    assert contents["/world/odometry"].rows == ticks  # the controller's
    assert contents["/world/odometry"].timelines == {"sim_time", "step", "episode"}
    for entity in ("/world/truth/walls", "/world/truth/goal", "/world/sonar",
                   "/world/camera/blobs", "/world/estimate/box/ellipse", "/task/cells",
                   "/task/cell", "/task/subtask", "/learning/transition", "/learning/q",
                   "/learning/vssp", "/learning/plan", "/learning/plan/value",
                   "/learning/episode_steps"):
        assert entity in contents, entity


@pytest.mark.slow
def test_plan_and_steps_for_each_episode(run_dir: Path) -> None:
    path = run_dir / "recording.rrd"
    for entity in ("/learning/plan", "/learning/episode_steps"):
        assert set(timeline_values(path, entity, "episode")) == set(range(EPISODES)), entity
