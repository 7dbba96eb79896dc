"""One writer per state directory (issue 13): a second controller, ``sspql sim`` or learner on
the same directory is refused at once in one line naming the holder; a holder killed with
SIGKILL leaves no stale lock; ``sspql sim`` hands its lock to its controller, so a second
launcher touches nothing of the first run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
from support.durable_child import SPEC
from support.processes import ProcessGroup
from support.waiting import wait_for

from controller.durable import DirectoryLock, DurableLearner, StateLocked
from controller.durable.cli import main as state_main
from controller.durable.lock import LOCK_NAME, holder
from controller.durable.store import JOURNAL_NAME
from interfaces.session import loopback
from runtime.processes import free_port

DEADLINE_S = 60.0


def _wait_for_holder(directory: Path, child: subprocess.Popen[bytes]) -> dict[str, object]:
    """The identity in ``directory``'s lock file once ``child`` wrote it (deadline-bound)."""
    path = directory / LOCK_NAME

    def identity() -> dict[str, object]:
        try:
            written: dict[str, object] = json.loads(path.read_text())
        except (OSError, ValueError):
            return {}
        return written

    wait_for(lambda: identity().get("pid") == child.pid, DEADLINE_S, "the holder to take the lock",
             alive=child)
    return identity()


def _refused(processes: ProcessGroup, *args: str) -> str:
    """Run ``sspql <args>``, which must fail at once; its stderr."""
    child = processes.start(*args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, stderr = child.communicate(timeout=DEADLINE_S)
    assert child.returncode == 1, stderr.decode()
    return stderr.decode()


def test_a_second_writer_in_one_process_is_refused_naming_the_first(tmp_path: Path) -> None:
    with DurableLearner(tmp_path / "approach", SPEC):
        with pytest.raises(StateLocked, match=rf"in use by pid {os.getpid()} \(") as refused:
            DurableLearner(tmp_path / "approach", SPEC)
        assert "\n" not in str(refused.value)
    with DurableLearner(tmp_path / "approach", SPEC) as learner:  # released on close
        assert learner.progress.seq == 0
    assert "pid" in holder(tmp_path / "approach" / LOCK_NAME)
    assert holder(tmp_path / "nowhere" / LOCK_NAME) == "an unknown process"
    assert not (tmp_path / "nowhere").exists()


def test_a_second_controller_is_refused_and_a_killed_holder_leaves_no_lock(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    state = tmp_path / "state"
    # The first controller restores its learners and then waits for a base that never comes.
    nowhere = loopback(free_port())  # nothing listens there: it never talks to anyone
    first = processes.start("controller", "--state-dir", str(state), "--drivers", "",
                            "--connect", nowhere,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    identity = _wait_for_holder(state, first)
    assert str(identity["command"]).startswith("sspql controller --state-dir")

    stderr = _refused(processes, "controller", "--state-dir", str(state), "--connect", nowhere)
    assert stderr.count("\n") == 1 and "Traceback" not in stderr
    assert stderr.startswith(f"sspql controller: {state} is in use by pid {first.pid} "
                             f"(sspql controller --state-dir")
    assert f"since {identity['since']}" in stderr
    # the learner directories are locked by the first too
    with pytest.raises(StateLocked, match=f"pid {first.pid}"):
        DurableLearner(state / "approach", SPEC)

    first.send_signal(signal.SIGKILL)
    first.wait(timeout=10)
    with DirectoryLock(state) as lock:  # the kernel released it: no stale lock
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()


@pytest.mark.slow
def test_sim_refuses_a_second_run_on_its_state_without_touching_the_first(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    first = processes.start(
        "sim", *("--episodes", "100", "--max-episode-ticks", "300", "--out", str(out)),
        *("--rerun", "off"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    run = out / "runs" / "001"  # the first run's folder (a refused run makes none)
    records = run / "episodes.jsonl"
    wait_for(lambda: records.exists() and records.read_bytes().count(b"\n") >= 1, DEADLINE_S,
             "a finished episode", alive=first, interval=0.1)
    before = records.read_bytes()
    logs = {name: (run / name).stat().st_size for name in ("controller.log", "sim-base.log")}

    stderr = _refused(processes, "sim", "--out", str(out), "--episodes", "1", "--rerun", "off")
    assert stderr.count("\n") == 1
    assert stderr.startswith(f"sspql sim: {out / 'state'} is in use by pid {first.pid} (sspql sim")
    stderr = _refused(processes, "controller", "--state-dir", str(out / "state"),
                      "--connect", loopback(free_port()))
    assert f"in use by pid {first.pid} (sspql sim" in stderr

    # The first run went on, under the lock it handed its controller; nothing was truncated.
    assert first.poll() is None
    assert records.read_bytes().startswith(before)
    assert all((run / name).stat().st_size >= size for name, size in logs.items())
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["001"]
    wait_for(lambda: records.read_bytes().count(b"\n") > before.count(b"\n"), DEADLINE_S,
             "the first run to go on learning", alive=first, interval=0.1)
    first.send_signal(signal.SIGINT)
    _, stderr_bytes = first.communicate(timeout=30)
    assert b"stopped by SIGINT; both nodes shut down" in stderr_bytes, stderr_bytes.decode()
    assert b"Traceback" not in (run / "controller.log").read_bytes()


def test_state_reset_is_refused_while_a_writer_holds_the_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "state"
    with DurableLearner(state / "approach", SPEC) as learner:
        learner.record_step(0, 0, 0.0, 1, False)
    with DirectoryLock(state):  # a controller running on it
        assert state_main(["reset", str(state), "--yes"]) == 1
    assert f"in use by pid {os.getpid()}" in capsys.readouterr().err
    assert (state / "approach" / JOURNAL_NAME).exists()
    assert state_main(["reset", str(state), "--yes"]) == 0
    assert not (state / "approach" / JOURNAL_NAME).exists()
