"""The deployment wiring across processes: nodes started from a deployment file under a fake
systemd (notify socket), durable learning resumed after a SIGKILL, and a driver's fault
pausing the controller until it clears.

Every process comes from the ``processes`` fixture (killed when the test ends) and every wait
has a deadline.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgspec
import pytest
from support.nodes import KEYS, Probe, node_args
from support.processes import ROOT, ProcessGroup
from support.waiting import wait_for

from controller.durable import open_read_only
from controller.learners import COUNTER_NAME
from controller.results import EpisodeRecord
from interfaces.codec import encode
from interfaces.messages import CmdVel, ControllerState, Fault
from interfaces.session import loopback
from runtime.processes import free_port

pytestmark = pytest.mark.slow

START_S = 30.0
"""Deadline for nodes to start and be seen (imports take seconds on a loaded machine)."""

WATCHDOG_USEC = 400_000
"""The fake systemd's watchdog: WATCHDOG=1 expected every ~0.2 s."""


def deployment(tmp_path: Path, port: int) -> Path:
    """A simulated deployment in ``tmp_path``: the sim base listening on ``port``, short
    episodes and approach sub-episodes (so sub-task episodes end and snapshots are written),
    learned state in ``tmp_path/state``, episode records in ``tmp_path/episodes.jsonl``."""
    path = tmp_path / "sim.toml"
    path.write_text(f"""
robot = "sim"
[zenoh.sim-base]
listen = ["tcp/127.0.0.1:{port}"]
[zenoh.default]
connect = ["tcp/127.0.0.1:{port}"]
[state]
dir = "state"
snapshot_every = 2
[logging]
level = "INFO"
[controller]
max_episode_ticks = 150
episodes_file = "episodes.jsonl"
[controller.task]
approach_max_steps = 4
[sim]
""")
    return path


def records(path: Path) -> list[EpisodeRecord]:
    """The complete episode records written so far."""
    if not path.exists():
        return []
    lines = path.read_bytes().split(b"\n")[:-1]
    return [msgspec.json.decode(line, type=EpisodeRecord) for line in lines if line]


def running_past(episode: int, message: str) -> bool:
    """Whether ``message`` is a controller's status line running task episode ``episode`` or
    a later one (each episode began with a reset the base answered)."""
    match = re.match(r"STATUS=running episode (\d+) \w+", message)
    return match is not None and int(match.group(1)) >= episode


@pytest.fixture
def notify_sockets(tmp_path: Path) -> Iterator[Callable[[str], tuple[str, socket.socket]]]:
    """Unix datagram sockets standing in for systemd's, one per node."""
    made: list[socket.socket] = []

    def make(name: str) -> tuple[str, socket.socket]:
        path = tmp_path / f"notify-{name}"
        server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        server.bind(str(path))
        made.append(server)
        return str(path), server

    try:
        yield make
    finally:
        for server in made:
            server.close()


def receive_until(server: socket.socket, done: Callable[[list[str]], bool],
                  timeout: float) -> list[str]:
    """Notify messages received until ``done(messages)`` holds; AssertionError at the deadline."""
    messages: list[str] = []
    deadline = time.monotonic() + timeout
    while not done(messages):
        remaining = deadline - time.monotonic()
        assert remaining > 0, f"timed out; received {messages[-10:]}"
        server.settimeout(remaining)
        try:
            messages.append(server.recv(4096).decode())
        except TimeoutError:
            continue
    return messages


def test_nodes_from_a_deployment_file_speak_the_notify_protocol(
    tmp_path: Path, processes: ProcessGroup,
    notify_sockets: Callable[[str], tuple[str, socket.socket]],
) -> None:
    config = str(deployment(tmp_path, free_port()))
    started = {}
    with contextlib.ExitStack() as logs:
        for name in ("sim-base", "controller"):
            path, server = notify_sockets(name)
            env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(WATCHDOG_USEC)}
            log = logs.enter_context((tmp_path / f"{name}.log").open("wb"))
            child = processes.start(name, "--config", config, env=env, stdout=log, stderr=log)
            started[name] = (child, server)

        def served(messages: list[str]) -> bool:
            return "READY=1" in messages and messages.count("WATCHDOG=1") >= 3

        for name, (_, server) in started.items():
            messages = receive_until(server, served, START_S)
            assert messages[0] == "READY=1", (name, messages)  # nothing before activation
        # From here on nobody reads the base's socket (a supervisor fallen behind): its queue
        # fills within seconds, and the base must go on answering resets (it hung there once).
        controller, server = started["controller"]
        status = receive_until(server, lambda m: any(running_past(3, x) for x in m), 10.0)
        assert all(m == "WATCHDOG=1" or m.startswith("STATUS=") for m in status), status
        controller.send_signal(signal.SIGTERM)
        receive_until(server, lambda m: bool(m) and m[-1] == "STOPPING=1", 10.0)
        assert controller.wait(timeout=20) == 0
    for name in started:
        text = (tmp_path / f"{name}.log").read_text()
        assert "Traceback" not in text, text
    assert open_read_only(tmp_path / "state" / "approach").spec.n_states == 432  # durable


def test_learning_resumes_where_a_killed_controller_stopped(
    tmp_path: Path, processes: ProcessGroup
) -> None:
    config = str(deployment(tmp_path, free_port()))
    state, episodes = tmp_path / "state", tmp_path / "episodes.jsonl"
    processes.start("sim-base", "--config", config, stderr=subprocess.DEVNULL)
    first = processes.start("controller", "--config", config, stderr=subprocess.DEVNULL)
    wait_for(lambda: len(records(episodes)) >= 3, START_S, "three episodes", alive=first)
    first.send_signal(signal.SIGKILL)  # no snapshot on the way out: the journal must do
    first.wait(timeout=10)
    before = {d: open_read_only(state / d).progress for d in ("approach", "turn")}
    assert before["approach"].steps > 0 and before["approach"].episodes > 0
    shown = subprocess.run(  # noqa: S603 - our own entry point
        [sys.executable, "-m", "sspql.cli", "state", "show", str(state)],
        capture_output=True, text=True, timeout=60, cwd=ROOT, check=True,
    ).stdout
    assert (f"journal: {before['approach'].seq} rows, {before['approach'].steps} steps, "
            f"{before['approach'].episodes} episodes") in shown
    next_episode = msgspec.json.decode((state / COUNTER_NAME).read_bytes())["next_episode"]
    assert next_episode >= 3

    log = tmp_path / "resumed.log"
    with log.open("wb") as out:
        resumed = processes.start("controller", "--config", config, "--episodes", "1",
                                  stdout=out, stderr=out)
        assert resumed.wait(timeout=START_S + 30) == 0, log.read_text()
    text = log.read_text()
    steps, done = before["approach"].steps, before["approach"].episodes
    assert f"approach {steps} steps / {done} episodes" in text, text  # restored, not reset
    assert f"next task episode {next_episode}" in text
    new = [r for r in records(episodes) if r.episode >= next_episode]
    assert [r.episode for r in new] == [next_episode]  # numbering goes on, not from 0
    after = open_read_only(state / "approach").progress
    assert after.seq >= before["approach"].seq and after.steps >= steps
    assert after.episodes >= done


def test_a_driver_fault_pauses_the_controller_until_it_clears(processes: ProcessGroup) -> None:
    base_ep, ctl_ep = loopback(free_port()), loopback(free_port())
    processes.start(*node_args("controller", base_ep, "--listen", ctl_ep))
    processes.start(*node_args("sim-base", base_ep))
    with Probe([base_ep, ctl_ep]) as probe:
        states = probe.watch(KEYS.controller_state, ControllerState)
        commands = probe.watch(KEYS.cmd_vel, CmdVel)
        probe.wait(lambda: any(s.step > 2 and not s.paused for s in states), START_S,
                   "learning steps")
        probe.put(KEYS.fault("camera"), encode(Fault(source="camera", message="not ours",
                                                     active=True)))
        probe.put(KEYS.fault("sim-base"), encode(Fault(source="sim-base",
                                                       message="axis 0: overcurrent",
                                                       active=True)))
        probe.wait(lambda: states[-1].paused, 5.0, "the controller to pause")
        paused = probe.snapshot(KEYS.controller_state)[-1]
        assert paused.reason == "fault of sim-base: axis 0: overcurrent", paused.reason
        probe.wait(lambda: commands[-1].linear == commands[-1].angular == 0.0, 5.0,
                   "a zero command")
        probe.put(KEYS.fault("sim-base"), encode(Fault(source="sim-base",
                                                       message="cleared: axis 0",
                                                       active=False)))
        # resumes although the camera (not a driver of this controller) still reports one
        probe.wait(lambda: not states[-1].paused and states[-1].step > paused.step, 10.0,
                   "the controller to resume learning")


def test_sim_runs_keep_learning_in_their_state_directory(
    tmp_path: Path, processes: ProcessGroup
) -> None:
    out = tmp_path / "run"
    summaries = []
    for run in (1, 2):  # the second run goes on from the first
        launcher = processes.start(
            "sim", "--episodes", "1", "--max-episode-ticks", "200", "--out", str(out),
            "--rerun", "off", "--timeout", "60", stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )
        stdout, stderr = launcher.communicate(timeout=90)
        assert launcher.returncode == 0, stderr.decode()
        assert f"learned state in {out / 'state'}".encode() in stdout
        summaries.append(msgspec.json.decode((out / "runs" / f"00{run}" / "summary.json")
                                             .read_bytes()))
    assert [s["episodes"] for s in summaries] == [[0], [1]]  # each run's record kept
    assert open_read_only(out / "state" / "approach").progress.steps == sum(
        s["steps"]["approach"][0] for s in summaries)
