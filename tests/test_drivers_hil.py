"""Hardware in the loop: the controller learning through the real drivers and the emulators.

Processes, as deployed: ``sspql emulator hil-world`` (world + ODrive pair on an SLCAN pty +
MAVLink sonar pty + camera frame file), ``sspql driver can-base|sonar|camera`` and
``sspql controller``, configured by ``config/hil.toml`` (device paths moved into the test's
temporary directory, Zenoh on free ports). The test watches the ground truth and the
controller's state until the robot has moved and learning steps have happened.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import IO

import pytest
import zenoh
from conftest import ProcessGroup, free_port

from interfaces.codec import decode
from interfaces.keys import Keys
from interfaces.messages import ControllerState, SimTruth
from interfaces.session import ZenohConfig, loopback, open_session

ROOT = Path(__file__).resolve().parent.parent
DEADLINE_S = 60.0
LEARNING_STEPS = 3


def hil_config(tmp_path: Path) -> Path:
    """config/hil.toml with its device paths inside ``tmp_path``."""
    text = (ROOT / "config" / "hil.toml").read_text()
    assert "../runs/hil/" in text
    path = tmp_path / "hil.toml"
    path.write_text(text.replace("../runs/hil/", f"{tmp_path}/"))
    return path


class Watch:
    """The latest ground truth and controller state, from Zenoh's callback threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.first: SimTruth | None = None
        self.truth: SimTruth | None = None
        self.state: ControllerState | None = None

    def on_truth(self, sample: zenoh.Sample) -> None:
        truth = decode(sample.payload.to_bytes(), SimTruth)
        with self.lock:
            self.first = self.first or truth
            self.truth = truth

    def on_state(self, sample: zenoh.Sample) -> None:
        state = decode(sample.payload.to_bytes(), ControllerState)
        with self.lock:
            self.state = state

    def moved(self) -> float:
        with self.lock:
            if self.first is None or self.truth is None:
                return 0.0
            return math.hypot(
                self.truth.robot_x - self.first.robot_x, self.truth.robot_y - self.first.robot_y
            )

    def steps(self) -> int:
        with self.lock:
            return self.state.step if self.state is not None else 0


@pytest.mark.slow
def test_controller_learns_through_the_real_drivers(
    tmp_path: Path, processes: ProcessGroup
) -> None:
    config = hil_config(tmp_path)
    hub, observer = loopback(free_port()), loopback(free_port())
    logs: dict[str, IO[bytes]] = {}

    def start(name: str, *args: str) -> None:
        logs[name] = open(tmp_path / f"{name}.log", "wb")  # noqa: SIM115 - closed below
        processes.start(*args, stdout=logs[name], stderr=logs[name])

    watch = Watch()
    keys = Keys("hil")
    try:
        with open_session(ZenohConfig(listen=[observer])) as session:
            subscribers = [
                session.declare_subscriber(keys.sim_truth, watch.on_truth),
                session.declare_subscriber(keys.controller_state, watch.on_state),
            ]
            # the controller listens (config/hil.toml); everyone else connects to it
            start(
                "controller", "controller", "--robot", "hil", "--mode", "realtime",
                "--drivers", "can-base,sonar,camera", "--listen", hub, "--connect", observer,
                "--episodes-file", str(tmp_path / "episodes.jsonl"),
            )  # fmt: skip
            start(
                "hil-world", "emulator", "hil-world", "--config", str(config),
                "--ports-file", str(tmp_path / "ports.json"), "--connect", hub,
                "--connect", observer,
            )  # fmt: skip
            ports = tmp_path / "ports.json"
            assert wait_for(ports.exists, 20.0), "hil-world did not create its ports"
            for driver in ("can-base", "sonar", "camera"):
                start(driver, "driver", driver, "--config", str(config), "--connect", hub)
            learned = wait_for(
                lambda: watch.moved() > 0.1 and watch.steps() >= LEARNING_STEPS, DEADLINE_S
            )
            assert learned, (
                f"moved {watch.moved():.2f} m, {watch.steps()} learning steps\n"
                + tails(tmp_path, logs)
            )
            links = json.loads(ports.read_text())
            assert Path(links["can_link"]).is_symlink() and Path(links["sonar_link"]).is_symlink()
            for subscriber in subscribers:
                subscriber.undeclare()
    finally:
        processes.kill_all()
        for log in logs.values():
            log.close()
    for driver in ("can-base", "sonar", "camera"):
        text = (tmp_path / f"{driver}.log").read_text()
        assert "Traceback" not in text, text
        assert "inactive -> active" in text


def wait_for(condition: object, timeout: float) -> bool:
    """Poll ``condition`` until it is true or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if callable(condition) and condition():
            return True
        time.sleep(0.1)
    return False


def tails(tmp_path: Path, logs: dict[str, IO[bytes]]) -> str:
    """The last lines of every process's log, for a failure message."""
    parts = []
    for name, log in logs.items():
        log.flush()
        lines = (tmp_path / f"{name}.log").read_text(errors="replace").splitlines()[-15:]
        parts.append(f"--- {name}\n" + "\n".join(lines))
    return "\n".join(parts)
