"""Hardware in the loop: the controller learning through the real drivers and the emulators.

Processes, as deployed: ``sspql emulator hil-world`` (world + ODrive pair on an SLCAN pty +
MAVLink sonar pty + camera frame file), ``sspql driver can-base|sonar|camera`` and
``sspql controller``, configured by ``config/hil.toml`` (device paths moved into the test's
temporary directory, Zenoh on free ports). The test watches the ground truth and the
controller's state until the robot has moved and learning steps have happened.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

import pytest
from support.nodes import LEARNING_STEPS, Watch
from support.processes import ROOT, ProcessGroup
from support.waiting import wait_for

from interfaces.keys import Keys
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.processes import free_port

DEADLINE_S = 60.0


def hil_config(tmp_path: Path) -> Path:
    """config/hil.toml with its device paths inside ``tmp_path``."""
    text = (ROOT / "config" / "hil.toml").read_text()
    assert "../runs/hil/" in text
    path = tmp_path / "hil.toml"
    path.write_text(text.replace("../runs/hil/", f"{tmp_path}/"))
    return path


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
            wait_for(ports.exists, 20.0, "hil-world to create its ports", interval=0.1)
            for driver in ("can-base", "sonar", "camera"):
                start(driver, "driver", driver, "--config", str(config), "--connect", hub)
            wait_for(
                lambda: watch.moved() > 0.1 and watch.steps() >= LEARNING_STEPS, DEADLINE_S,
                lambda: f"learning: moved {watch.moved():.2f} m, {watch.steps()} learning steps\n"
                + tails(tmp_path, logs), interval=0.1,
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


def tails(tmp_path: Path, logs: dict[str, IO[bytes]]) -> str:
    """The last lines of every process's log, for a failure message."""
    parts = []
    for name, log in logs.items():
        log.flush()
        lines = (tmp_path / f"{name}.log").read_text(errors="replace").splitlines()[-15:]
        parts.append(f"--- {name}\n" + "\n".join(lines))
    return "\n".join(parts)
