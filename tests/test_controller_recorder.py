"""A short in-process run through the controller and simulator recorders, read back.

World, sensors, BoxPushTask and SSPQL agents are the real ones; the lockstep loop of
``bench.recording_overhead`` stands in for the Zenoh nodes (same calls, one process). Short
sub-task step limits make several sub-task episodes end in a few thousand ticks; the scene is reset
every ``TICKS_PER_EPISODE`` ticks, so the run spans several task episodes.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from bench.recording_overhead import LockstepRun, lockstep_run
from controller.recorder import cell_outlines
from controller.task import Discretiser, EpisodeEnd, TaskConfig, Transition
from runtime.recording.contents import EntityInfo, summarise, timeline_values
from runtime.recording.names import APP_ID
from runtime.recording.parts import rerun_cli
from runtime.recording.sinks import init, new_recording_id
from runtime.recording.stream import Recording

TASK_EPISODES = 3
TICKS_PER_EPISODE = 2000
"""Long enough that every scene ends a learned sub-task episode: on the robot's task an
approach step can take over 100 ticks (searches again, primitives stopped at a wall)."""
LIMITS = TaskConfig(approach_max_steps=12, turn_max_steps=6)

ALL_TIMELINES = {"sim_time", "step", "episode"}


@dataclass
class Run:
    """What the loop saw, to compare with what the recording holds."""

    path: Path
    contents: dict[str, EntityInfo]
    steps: list[Transition] = field(default_factory=list)
    ends: list[EpisodeEnd] = field(default_factory=list)


def run_task(rec: Recording, task_episodes: int) -> LockstepRun:
    """``task_episodes`` scenes of ``TICKS_PER_EPISODE`` ticks with short step limits."""
    return lockstep_run(rec, ticks=task_episodes * TICKS_PER_EPISODE,
                        episode_ticks=TICKS_PER_EPISODE, task_config=LIMITS)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    out = tmp_path_factory.mktemp("run")
    result = run_task(init(APP_ID, new_recording_id(), "file", out_dir=out), TASK_EPISODES)
    path = out / "recording.rrd"
    yield Run(path, summarise(path), result.steps, result.ends)


def test_rerun_accepts_the_file(run: Run) -> None:
    tool = rerun_cli()
    assert tool is not None
    result = subprocess.run([tool, "rrd", "verify", str(run.path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize(
    "entity",
    ["/world/truth/walls", "/world/truth/floor", "/world/odometry/heading", "/world/camera/fov",
     "/task/frame", "/task/box", "/task/cells", "/task/region_a"],
)
def test_unchanging_geometry_is_static(run: Run, entity: str) -> None:
    info = run.contents[entity]
    assert info.static and info.rows == 0


@pytest.mark.parametrize("entity", ["/world/truth/robot", "/world/truth/box"])
def test_truth_every_tick_on_simulated_time(run: Run, entity: str) -> None:
    info = run.contents[entity]
    assert info.rows == TASK_EPISODES * TICKS_PER_EPISODE
    assert info.timelines == {"sim_time"}


def test_goal_logged_per_scene(run: Run) -> None:
    assert run.contents["/world/truth/goal"].rows == TASK_EPISODES


@pytest.mark.parametrize(
    "entity",
    ["/world/odometry", "/world/sonar", "/world/camera/blobs", "/world/cmd_vel"],
)
def test_controller_world_every_tick_on_all_timelines(run: Run, entity: str) -> None:
    info = run.contents[entity]
    assert info.rows == TASK_EPISODES * TICKS_PER_EPISODE
    assert info.timelines == ALL_TIMELINES


@pytest.mark.parametrize(
    "entity",
    ["/world/estimate/box", "/world/estimate/box/ellipse", "/world/estimate/goal",
     "/world/estimate/goal/ellipse"],
)
def test_estimates_sampled_and_at_every_step(run: Run, entity: str) -> None:
    """Every 0.5 s of simulated time (5 ticks) and at each learning step."""
    info = run.contents[entity]
    ticks = TASK_EPISODES * TICKS_PER_EPISODE
    assert ticks // 5 <= info.rows <= ticks // 5 + len(run.steps) + TASK_EPISODES
    assert info.timelines == ALL_TIMELINES


@pytest.mark.parametrize(
    "entity",
    ["/learning/transition", "/learning/plan", "/learning/plan/value", "/learning/plan/cost",
     "/learning/q", "/learning/vssp", "/learning/episode_steps", "/task/state", "/task/cell",
     "/task/robot",
     "/world/estimate/task_frame"],
)
def test_every_learning_step_recorded(run: Run, entity: str) -> None:
    assert len(run.steps) > 30
    info = run.contents[entity]
    assert info.rows == len(run.steps)
    assert info.timelines == ALL_TIMELINES


def test_steps_timeline_counts_learning_steps(run: Run) -> None:
    assert timeline_values(run.path, "/learning/transition", "step") == list(
        range(1, len(run.steps) + 1)
    )


def test_plan_and_steps_series_for_each_episode(run: Run) -> None:
    learned = [end for end in run.ends if end.subtask in ("approach", "turn")
               and end.outcome != "interrupted"]
    episodes = set(range(1, TASK_EPISODES + 1))
    assert {end.episode for end in learned} == episodes
    for subtask in ("approach", "turn"):
        ends = [end for end in learned if end.subtask == subtask]
        entity = f"/learning/steps/{subtask}"
        if ends:
            assert run.contents[entity].rows == len(ends)
            assert timeline_values(run.path, entity, "episode") == [e.episode for e in ends]
    assert set(timeline_values(run.path, "/learning/plan", "episode")) == episodes
    assert run.contents["/learning/graph/approach"].rows == sum(
        end.subtask == "approach" for end in learned
    )
    assert run.contents["/learning/graph/approach/edges"].rows == run.contents[
        "/learning/graph/approach"].rows
    assert run.contents["/learning/graph/plan"].rows == run.contents["/learning/plan"].rows
    for grid in ("cells", "region_a", "axes"):
        assert run.contents[f"/learning/graph/{grid}"].static
    assert run.contents["/learning/q_table/approach"].rows >= 1


def test_sub_task_changes_are_logged(run: Run) -> None:
    assert run.contents["/task/subtask"].rows >= 2  # search, then approach at least


def test_cells_cover_every_position_cell() -> None:
    outlines = cell_outlines(Discretiser())
    assert outlines.shape[0] == 36
    # sector k's outline spans bearings 30k..30k+30 degrees
    corner = outlines[13, -2]  # ring 1, sector 1: the outer arc ends back at 30 degrees
    assert np.isclose(np.degrees(np.arctan2(corner[1], corner[0])), 30.0)


def test_recording_off_runs_the_same_task(tmp_path: Path) -> None:
    """Recording never changes control: the same seed gives the same transitions."""
    off = run_task(init(APP_ID, new_recording_id(), "off"), 1)
    on = run_task(init(APP_ID, new_recording_id(), "file", out_dir=tmp_path), 1)
    assert off.steps == on.steps and len(on.steps) > 5
