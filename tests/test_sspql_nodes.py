"""The deployment wiring in one process: what a deployment file gives each node, how the
command line overrides it, the drivers' view of the file, and the learners' persistence."""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
from support.processes import ROOT

from controller.cli import ControllerSetup, parse_args
from controller.config import ControllerConfig, LearnerConfig, StateConfig
from controller.durable import StateError
from controller.learners import COUNTER_NAME, agent_specs, open_learners
from drivers.runner import DriverSetup, parse_driver_args
from drivers.sonar_config import SonarDriverConfig
from interfaces.session import ZenohConfig, add_zenoh_arguments, loopback, zenoh_from_args
from runtime.notify import Notifier
from sim.base_node import SimBaseSetup
from sim.base_node import parse_args as parse_sim_base_args
from sspql.config import ConfigError, load
from sspql.nodes import SECTIONS, config_option

ENDPOINT = loopback(7447)


def _zenoh_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    return parser.parse_args(list(argv))


def test_zenoh_options_over_a_base_session() -> None:
    listen_only = zenoh_from_args(_zenoh_args("--listen", "tcp/127.0.0.1:9000"), listens=False)
    assert (listen_only.listen, listen_only.connect) == (["tcp/127.0.0.1:9000"], [])
    assert zenoh_from_args(_zenoh_args(), listens=False).connect == [ENDPOINT]
    assert zenoh_from_args(_zenoh_args(), listens=True).listen == [ENDPOINT]
    base = ZenohConfig(mode="client", connect=[ENDPOINT], config_file="/etc/acl.json5")
    assert zenoh_from_args(_zenoh_args(), listens=False, base=base) == base
    moved = zenoh_from_args(_zenoh_args("--listen", "tcp/127.0.0.1:9000"), listens=False,
                            base=base)
    assert moved == msgspec.structs.replace(base, listen=["tcp/127.0.0.1:9000"], connect=[])


def test_the_controller_gets_every_section_of_its_deployment_and_flags_win() -> None:
    robot = load(ROOT / "config" / "robot.toml")
    node, wiring = robot.controller, robot.wiring()
    assert node.primitives.timeout == 6.0  # robot.toml's, not the default
    assert wiring.state == robot.state
    base = ControllerSetup(node, robot.zenoh_for("controller"), "WARNING", wiring)
    setup, _ = parse_args(["--episodes", "3", "--seed", "5", "--state-dir", "/tmp/s",
                           "--connect", "tcp/127.0.0.1:9000"], base)
    config = setup.config
    assert (config.episodes, config.approach.seed, config.turn.seed) == (3, 5, 6)
    assert config.approach.params == node.approach.params  # the file's learner parameters
    assert setup.wiring.state == StateConfig(dir="/tmp/s",
                                             snapshot_every=robot.state.snapshot_every)
    assert (config.primitives, setup.wiring.drivers, setup.wiring.mode) == (
        node.primitives, wiring.drivers, "realtime")
    assert setup.zenoh.connect == ["tcp/127.0.0.1:9000"] and setup.zenoh.listen == []
    assert setup.log_level == "WARNING"
    plain, _ = parse_args(["--learner", "qlearning", "--no-sim"])
    assert plain.config.approach == LearnerConfig("qlearning", 0)
    assert (plain.wiring.sim, plain.wiring.mode, plain.wiring.state) == (False, "realtime", None)


def test_node_options_refuse_bad_values_with_a_usage_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        parse_args(["--mode", "lockstep", "--no-sim"])
    assert "lockstep needs a simulator" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_sim_base_args(["--scenarios", "z"])
    assert "unknown scenario 'z'" in capsys.readouterr().err
    sim = load(ROOT / "config" / "sim.toml")
    base = SimBaseSetup(sim.sim_base(), sim.zenoh_for("sim-base"))
    setup, _ = parse_sim_base_args(["--seed", "4", "--config", "x"], base,
                                   parents=[config_option()])
    assert setup.config == msgspec.structs.replace(sim.sim_base(), seed=4)
    assert setup.zenoh == sim.zenoh_for("sim-base")


def test_a_refused_deployment_file_stops_the_node_before_it_starts(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim]\n[zenoh.default]\nconnect = ['tcp/127.0.0.1:7447']\n"
                   "[controller]\nepisodez = 3\n")
    result = subprocess.run(  # noqa: S603 - our own entry point
        [sys.executable, "-m", "sspql.cli", "controller", "--config", str(bad)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )
    assert result.returncode == 2
    assert f"sspql controller: {bad}: controller.episodez: unknown key" in result.stderr


def test_a_driver_starts_without_the_numerical_and_device_libraries_of_other_nodes() -> None:
    # the loader validates the whole deployment file, so every node's config module is
    # imported; none may pull what only its node's work needs (scipy for the learners'
    # planning, OpenCV for the camera, pymavlink for the sonar ring)
    heavy = ("scipy", "cv2", "pymavlink")
    probe = (f"import sys, sspql.nodes, drivers.can_base; "
             f"print(' '.join(m for m in {heavy!r} if m in sys.modules))")
    result = subprocess.run(  # noqa: S603 - our own modules
        [sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=60,
        check=True,
    )
    assert result.stdout.split() == []


def test_drivers_read_their_credentials_file_with_variables_expanded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path / "credentials"))
    path = tmp_path / "robot.toml"
    path.write_text("""
robot = "r1"
[zenoh.default]
connect = ["tcp/127.0.0.1:7447"]
[zenoh.controller]
listen = ["tcp/127.0.0.1:7447"]
[zenoh.sonar]
connect = ["tcp/127.0.0.1:7448"]
config_file = "zenoh/peer.json5"
[zenoh_files]
can-base = "${CREDENTIALS_DIRECTORY}/zenoh.json5"
camera = "zenoh/acl/camera.json5"
[drivers.can_base]
[drivers.sonar]
[drivers.camera]
device = "0"
""")
    deployment = load(path)
    can = SECTIONS["can-base"](deployment)
    assert can.zenoh == ZenohConfig(connect=[ENDPOINT],
                                    config_file=str(tmp_path / "credentials" / "zenoh.json5"))
    camera = SECTIONS["camera"](deployment)
    assert isinstance(camera, DriverSetup)
    assert camera.zenoh.config_file == str(tmp_path / "zenoh" / "acl" / "camera.json5")
    assert camera.config.device == "0" and camera.robot == "r1"
    sonar = SECTIONS["sonar"](deployment)
    assert isinstance(sonar, DriverSetup)
    assert sonar.zenoh.config_file == str(tmp_path / "zenoh" / "peer.json5")
    assert sonar.zenoh.connect == ["tcp/127.0.0.1:7448"]
    moved, _ = parse_driver_args("test", "test", ["--listen", "tcp/127.0.0.1:9000"], sonar,
                                 SonarDriverConfig)
    assert (moved.zenoh.listen, moved.zenoh.connect, moved.zenoh.config_file) == (
        ["tcp/127.0.0.1:9000"], [], sonar.zenoh.config_file)
    assert (moved.robot, moved.config) == ("r1", sonar.config)
    path.write_text(path.read_text() + "[zenoh_files.x]\n")
    with pytest.raises(ConfigError, match=r"robot.toml: zenoh_files.x: Expected `str`"):
        load(path)


def test_durable_learners_keep_the_episode_count_and_memory_ones_start_at_zero(
    tmp_path: Path,
) -> None:
    config, state = ControllerConfig(), StateConfig(dir=str(tmp_path))
    with open_learners(agent_specs(config), state) as learners:
        assert learners.next_episode == 0
        learners.approach.observe(0, 1, 0.0, 1, False)
        learners.episode_started(6)
    with open_learners(agent_specs(config), state) as learners:
        assert learners.next_episode == 7
        assert "approach 1 steps / 0 episodes" in learners.describe()
    with open_learners(agent_specs(config), None) as learners:
        assert (learners.next_episode, learners.describe()) == (0, "learning in memory")
    (tmp_path / COUNTER_NAME).write_text("[]")
    with pytest.raises(StateError, match="not an episode counter"), \
            open_learners(agent_specs(config), state):
        pass
    other = msgspec.structs.replace(config, approach=LearnerConfig("qlearning"))
    (tmp_path / COUNTER_NAME).unlink()
    with pytest.raises(StateError, match="holds the experience of learner"), \
            open_learners(agent_specs(other), state):
        pass


def test_the_status_line_is_sent_only_when_it_changes(tmp_path: Path) -> None:
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(tmp_path / "notify"))
    server.settimeout(5.0)
    try:
        with Notifier(str(tmp_path / "notify")) as notifier:
            for text in ("episode 1 search", "episode 1 search", "episode 1 approach"):
                notifier.status(text)
            notifier.stopping()
        received = [server.recv(4096).decode() for _ in range(3)]
    finally:
        server.close()
    assert received == ["STATUS=episode 1 search", "STATUS=episode 1 approach", "STOPPING=1"]
