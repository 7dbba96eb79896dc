"""End to end: ``sspql sim`` runs controller and base as processes, learns, and is
deterministic in lockstep for a seed."""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
from support.processes import ProcessGroup
from support.waiting import wait_for

pytestmark = pytest.mark.slow

EPISODES = 3
TICKS = 700
"""Short episodes (70 s of simulated time each) keep the test to seconds."""


def test_sim_learns_and_two_runs_with_one_seed_agree(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    runs = [tmp_path / "first", tmp_path / "second"]
    launched = [
        processes.start(
            "sim",
            *("--episodes", str(EPISODES), "--seed", "7", "--out", str(out)),
            *("--max-episode-ticks", str(TICKS), "--timeout", "90", "--rerun", "off"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        for out in runs  # both at once: lockstep does not care how fast the machine is
    ]
    outputs = [child.communicate(timeout=100) for child in launched]
    for child, (stdout, stderr) in zip(launched, outputs, strict=True):
        assert child.returncode == 0, stderr.decode()
        assert b"box in goal in" in stdout
    first, second = (json.loads((out / "runs" / "001" / "summary.json").read_text())
                     for out in runs)

    assert set(first["steps"]) == {"search", "approach", "turn", "push"}
    assert all(len(steps) == EPISODES for steps in first["steps"].values())
    assert first["wall_s"] > 0 and first["ticks_per_s"] > 0
    assert first["interrupted"] == [] and first["ended"] == "finished"
    assert all(ticks <= TICKS for ticks in first["ticks"])
    # it learned: every episode took learning steps of approach (the robot starts outside "A")
    assert all(steps > 0 for steps in first["steps"]["approach"])
    assert sum(first["dropped"]["controller"].values()) == 0

    for key in ("steps", "ticks", "outcomes", "success", "scenarios"):
        assert first[key] == second[key], key


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sim_stops_both_nodes_cleanly_on_a_signal_and_keeps_finished_episodes(
    processes: ProcessGroup, tmp_path: Path, signum: signal.Signals
) -> None:
    out = tmp_path / "run"
    launcher = processes.start(
        "sim",
        *("--episodes", "100", "--max-episode-ticks", "300", "--out", str(out)),
        *("--rerun", "off"),
        stderr=subprocess.PIPE,
    )
    run = out / "runs" / "001"
    records = run / "episodes.jsonl"
    wait_for(lambda: records.exists() and records.read_bytes().count(b"\n") >= 1, 60.0,
             "a finished episode", alive=launcher, interval=0.1)
    launcher.send_signal(signum)
    _, stderr = launcher.communicate(timeout=20)
    assert launcher.returncode == 128 + signum, stderr.decode()
    # both nodes exited through their own shutdown path (motors zeroed, session closed):
    # only that path writes the result file
    for node in ("controller", "sim-base"):
        assert (run / f"{node}.result.json").exists(), node
    summary = json.loads((run / "summary.json").read_text())
    finished = [json.loads(line) for line in records.read_text().splitlines()]
    finished = [r for r in finished if r["outcome"] != "interrupted"]
    assert summary["ended"] == "interrupted"
    assert len(finished) >= 1 and summary["episodes"] == [r["episode"] for r in finished]


def test_a_service_run_replays_in_one_process(processes: ProcessGroup, tmp_path: Path) -> None:
    """``sspql sim`` and ``sspql inprocess`` with one seed and tick limit give the same
    episodes (one scene, one run clock, sensors read on the same ticks with the same noise),
    down to the last bit of every tick's command, although only the service run records (its
    run log reads the estimates every few ticks). Seed 8's second episode begins a push: its
    commands steer by the filtered estimates, where a read that moved a result would show."""
    from controller.runlog import RUNLOG_FILE, Tick, read_rows
    from interfaces.messages import CmdVel, Odometry
    from sim.inprocess import run

    episodes, ticks, seed = 2, 1500, 8
    child = processes.start(
        "sim",
        *("--episodes", str(episodes), "--seed", str(seed), "--out", str(tmp_path)),
        *("--max-episode-ticks", str(ticks), "--timeout", "120", "--rerun", "off"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    _, stderr = child.communicate(timeout=130)
    assert child.returncode == 0, stderr.decode()
    run_dir = tmp_path / "runs" / "001"
    service = json.loads((run_dir / "summary.json").read_text())
    replayed: list[tuple[Odometry, CmdVel]] = []
    replay = run(episodes, seed, max_ticks=ticks, progress=False,
                 on_tick=lambda odom, command: replayed.append((odom, command)))
    assert service["success"] == [r.success for r in replay]
    assert service["outcomes"] == [r.ended for r in replay]  # in the same words
    assert service["ticks"] == [r.ticks for r in replay]
    assert service["steps"]["approach"] == [sum(r.approach_steps) for r in replay]
    assert service["steps"]["turn"] == [sum(r.turn_steps) for r in replay]
    assert service["steps"]["search"] == [r.search_ticks for r in replay]
    assert service["steps"]["push"] == [r.push_ticks for r in replay]
    assert replay[1].push_ticks > 0  # the push happened: there are estimate-steered commands
    assert service["pushes"] == [r.push_outcomes for r in replay]  # counted the same way
    rows, _ = read_rows(run_dir / RUNLOG_FILE)
    logged = [(r.odom, r.command) for r in rows if isinstance(r, Tick) and r.command is not None]
    assert len(logged) == len(replayed) > sum(service["ticks"]) - episodes
    for (odom, command), (odom_again, command_again) in zip(logged, replayed, strict=True):
        assert (odom.tick, odom.stamp, odom.x, odom.y, odom.theta) == (
            odom_again.tick, odom_again.stamp, odom_again.x, odom_again.y, odom_again.theta)
        assert (command.linear, command.angular) == (command_again.linear, command_again.angular)


def test_a_failed_run_still_writes_its_summary(processes: ProcessGroup, tmp_path: Path) -> None:
    launcher = processes.start(  # times out while the nodes are still starting
        "sim", "--out", str(tmp_path), "--timeout", "0.2", "--rerun", "off",
        stderr=subprocess.PIPE,
    )
    _, stderr = launcher.communicate(timeout=60)
    assert launcher.returncode == 1 and b"timed out after 0.2 s" in stderr, stderr.decode()
    summary = json.loads((tmp_path / "runs" / "001" / "summary.json").read_text())
    assert summary["ended"] == "failed" and summary["episodes"] == []
