"""``sspql fleet`` end to end: two controller + sim-base pairs behind the fleet's ACL router,
sharing what they learn; every count adds up."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from support.processes import ProcessGroup

from controller.durable import open_read_only
from runtime.recording.contents import summarise
from sim.fleet import main as fleet_main
from sspql.config import ConfigError, check


def test_two_robots_learn_together_and_every_transition_is_counted_once(
    tmp_path: Path, processes: ProcessGroup
) -> None:
    out = tmp_path / "fleet"
    child = processes.start("fleet", "--robots", "2", "--episodes", "1", "--seed", "3",
                            "--out", str(out), "--max-episode-ticks", "1500", "--timeout", "100",
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stdout, stderr = child.communicate(timeout=110)
    assert child.returncode == 0, stderr.decode()[-2000:]
    lines = stderr.decode().splitlines()
    assert any(line.startswith("robot1 episode 0:") for line in lines)  # progress per robot
    assert any(line.startswith("robot2 episode 0:") for line in lines)
    assert "transitions shared" in stdout.decode()
    fleet = json.loads((out / "fleet.json").read_text())
    assert fleet["ended"] == "finished" and fleet["share"] is True
    assert [r["robot"] for r in fleet["per_robot"]] == ["robot1", "robot2"]
    assert [r["seed"] for r in fleet["per_robot"]] == [3, 4]
    assert 15 < fleet["bytes_per_transition"] < 60
    stats = {r["robot"]: r["fleet"] for r in fleet["per_robot"]}
    for robot, other in (("robot1", "robot2"), ("robot2", "robot1")):
        entry = next(r for r in fleet["per_robot"] if r["robot"] == robot)
        run = Path(entry["run_dir"])
        summary = json.loads((run / "summary.json").read_text())  # as sspql sim writes it
        assert summary["ended"] == "finished" and len(summary["outcomes"]) == 1
        own = sum(summary["steps"]["approach"]) + sum(summary["steps"]["turn"])
        assert stats[robot]["sent_transitions"] == own > 0
        learned = stats[robot]["absorbed"].get(other, 0) + stats[robot]["from_snapshots"].get(
            other, 0)
        assert 0 < learned <= stats[other]["sent_transitions"]
        assert stats[robot]["dropped"] == {}
        # The learners restored from the state hold exactly their own and what they learned.
        state = out / robot / "state"
        held = sum(int(open_read_only(state / sub).agent.model.visits.sum())
                   for sub in ("approach", "turn"))
        assert held == own + learned
        assert (state / "fleet.sqlite").is_file()
        check(out / "fleet" / f"{robot}.toml")  # its deployment file, [fleet] included
        recorded = summarise(run / "recording.rrd")  # its learner seen through the fleet's
        assert {"/learning/plan/value", "/learning/q"} <= set(recorded)  # wrapper, as alone
    entities = summarise(out / "fleet" / "recording.rrd")
    assert {"/fleet/robot1/shared", "/fleet/robot2/shared", "/fleet/log",
            "/fleet/robot1/learned_from/robot2",
            "/fleet/robot2/learned_from/robot1"} <= set(entities)


def _deployment(tmp_path: Path, fleet: str) -> Path:
    file = tmp_path / "robot.toml"
    file.write_text(f'robot = "robot2"\n\n[zenoh.default]\nmode = "client"\n'
                    f'connect = ["tcp/127.0.0.1:7447"]\n\n[sim]\n\n[fleet]\n{fleet}\n')
    return file


def test_config_check_takes_a_fleet_section_and_refuses_a_bad_one(tmp_path: Path) -> None:
    good = check(_deployment(tmp_path, 'name = "site-a"\nmembers = ["robot1", "robot2"]'))
    assert good.fleet is not None and good.wiring().fleet == good.fleet
    for fleet, expected in (
        ('members = ["robot1", "robot3"]', "'robot2' is not a member of fleet"),
        ('members = ["robot2"]\nbatch = 0', "FleetConfig.batch must be in 1..512"),
        ('members = ["robot2", "robot2"]', "lists a robot twice"),
        ('members = ["robot2"]\nsubtasks = ["push"]', "FleetConfig.subtasks"),
        ('members = ["robot2"]\nbogus = 1', "bogus"),
    ):
        with pytest.raises(ConfigError, match=expected):
            check(_deployment(tmp_path, fleet))


@pytest.mark.parametrize(("args", "expected"), [
    (["--robots", "0"], "--robots must be >= 1, got 0"),
    (["--batch", "0"], "--batch: FleetConfig.batch must be in 1..512"),
    (["--episodes", "0"], "--episodes must be >= 1"),
])
def test_bad_options_are_one_line_refusals(tmp_path: Path, args: list[str], expected: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert fleet_main(["--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err
    assert expected in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "fleet.json").exists()
