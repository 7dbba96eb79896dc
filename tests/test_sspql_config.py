"""The deployment file: the examples are valid, and every kind of mistake is refused with the
file, the key path and what was expected."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
from support.processes import ROOT

from controller.learners import agent_specs
from controller.task import SSPQL_PARAMS, GuardConfig, PerceptionConfig, task_params
from controller.task.discretiser import N_TURN_STATES, Discretiser
from drivers.can_base import CanBaseConfig, LimitsConfig
from drivers.cli import DRIVERS
from drivers.odrive import DEFAULT_DBC
from drivers.sonar_config import SonarDriverConfig
from interfaces.session import ZenohConfig
from sspql.config import DRIVER_NODES, ConfigError, check, load, main
from sspql.nodes import driver_main

EXAMPLES = sorted((ROOT / "config").glob("*.toml"))

MINIMAL = """
[sim]
[zenoh.sim-base]
listen = ["tcp/127.0.0.1:7447"]
[zenoh.default]
connect = ["tcp/127.0.0.1:7447"]
"""
"""The smallest valid deployment: the simulated base listening, the controller connecting."""

HARDWARE = """
[drivers.can_base]
[zenoh.controller]
listen = ["tcp/127.0.0.1:7447"]
[zenoh.default]
connect = ["tcp/127.0.0.1:7447"]
"""


def _write(tmp_path: Path, text: str, name: str = "deploy.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _refused(tmp_path: Path, text: str) -> str:
    """The message a deployment file made of ``text`` is refused with."""
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as error:
        check(path)
    message = str(error.value)
    assert message.startswith(f"{path}: "), message
    return message.removeprefix(f"{path}: ")


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_deployment_is_valid(path: Path) -> None:
    deployment = check(path)
    assert deployment.controller.name in deployment.nodes()


def test_examples_cover_sim_robot_and_hil() -> None:
    assert {p.name for p in EXAMPLES} >= {"sim.toml", "robot.toml", "hil.toml"}
    robot = load(ROOT / "config" / "robot.toml")
    assert sorted(robot.driver_nodes()) == sorted(DRIVERS)  # every driver runs on the robot
    assert set(DRIVER_NODES.values()) == set(DRIVERS)
    for node in robot.nodes():  # nothing leaves the machine by default
        session = robot.zenoh_for(node)
        assert not session.allow_remote
        assert all("127.0.0.1" in e for e in (*session.listen, *session.connect))


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("bogus = 1\n" + MINIMAL,
         "bogus: unknown key (expected one of: robot, zenoh, zenoh_files, state, logging, "
         "controller, sim, drivers, fleet)"),
        (MINIMAL + "[controller.primitives]\nmax_linnear = 0.2\n",
         "controller.primitives.max_linnear: unknown key (expected one of: forward_distance,"),
        (MINIMAL + "[zenoh.controller]\nmode = 'peer'\nlisten_on = []\n",
         "zenoh.controller.listen_on: unknown key (expected one of: mode, listen, connect,"),
        (MINIMAL + "[state]\nsnapshot_every = 'often'\n",
         "state.snapshot_every: Expected `int`, got `str`"),
        (MINIMAL + "[state]\nkeep_snapshots = 1\n",
         "state: StateConfig.keep_snapshots must be >= 2"),
        (MINIMAL + "[logging]\nlevel = 'LOUD'\n",
         "logging.level: Invalid enum value 'LOUD' (expected one of: 'DEBUG', 'INFO', "
         "'WARNING', 'ERROR')"),
        (MINIMAL + "[zenoh.controller]\nmode = 'router'\nconnect = [1]\n",
         "zenoh.controller.connect[0]: Expected `str`, got `int`"),
        (MINIMAL + "[controller.approach]\nparams = { alhpa = 0.5 }\n",
         "controller.approach: unknown parameter 'alhpa' for learner 'sspql'"),
        (MINIMAL + "[controller.turn]\nparams = { epsilon = 1.5 }\n",
         "controller.turn: learner 'sspql': epsilon must be in [0.0, 1.0], got 1.5"),
        (MINIMAL + "[controller.turn]\nname = 'sarsa'\n",
         "controller.turn: unknown learner 'sarsa'"),
        (HARDWARE + "[drivers.can_base.limits]\nmax_linear = -1.0\n",
         "drivers.can_base.limits: LimitsConfig.max_linear must be positive, got -1.0"),
        (MINIMAL + "[sim.world]\ndt = 0.0\n", "sim.world: WorldConfig.dt must be in"),
        ("robot = 'my robot'\n" + MINIMAL, "robot 'my robot' must be letters, digits"),
    ],
    ids=["top-level", "nested", "zenoh", "type", "range", "literal", "list-item",
         "learner-param",
         "learner-range", "learner-name", "driver-range", "sim-range", "robot-name"],
)
def test_mistakes_are_refused_with_the_key_path_and_what_was_expected(
    tmp_path: Path, text: str, expected: str
) -> None:
    assert expected in _refused(tmp_path, text)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (MINIMAL + "[controller.primitives]\nmax_linear = 0.8\n",
         "controller.primitives.max_linear (0.8) exceeds the base's limit sim.max_linear (0.5)"),
        (HARDWARE + "[controller.search]\nturn_rate = 3.0\n",
         "controller.search.turn_rate (3) exceeds the base's limit "
         "drivers.can_base.limits.max_angular (2)"),
        (MINIMAL + "[drivers.sonar]\n", "sim and drivers both serve the controller"),
        ("[zenoh.default]\nlisten = ['tcp/127.0.0.1:7447']\n", "nothing provides the base"),
        ("[sim]\n[zenoh.sim-base]\nlisten = ['tcp/127.0.0.1:7447']\n",
         "zenoh.controller: the node neither listens nor connects"),
        (MINIMAL + "[zenoh.camera]\nlisten = ['tcp/127.0.0.1:7448']\n",
         "zenoh.camera: no such node in this deployment (nodes: controller, sim-base, default)"),
        (MINIMAL.replace("127.0.0.1:7447\"]\n[zenoh.default]", "0.0.0.0:7447\"]\n[zenoh.default]"),
         "zenoh.sim-base: endpoint 'tcp/0.0.0.0:7447' is not on loopback; set allow_remote"),
        (MINIMAL + "[sim.world]\nbox_side = 0.4\n",
         "sim.world.box_side (0.4) differs from controller.perception.box_side (0.3)"),
        (MINIMAL + "[zenoh_files]\ncontroller = 'missing.json5'\n",
         "Zenoh file of node controller: no such file"),
    ],
    ids=["speed", "yaw-rate", "sim-and-drivers", "no-base", "cannot-meet", "unknown-node",
         "not-loopback", "box-size", "zenoh-file"],
)
def test_inconsistent_deployments_are_refused(tmp_path: Path, text: str, expected: str) -> None:
    assert expected in _refused(tmp_path, text)


def test_toml_syntax_errors_and_missing_files(tmp_path: Path) -> None:
    assert "not valid TOML" in _refused(tmp_path, "[sim\n")
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "absent.toml")


def test_a_zenoh_file_with_a_bad_key_is_refused(tmp_path: Path) -> None:
    _write(tmp_path, "{ mode: 'peer', bogus: 1 }", "zenoh.json5")
    message = _refused(tmp_path, MINIMAL + "[zenoh_files]\ncontroller = 'zenoh.json5'\n")
    assert "of node controller" in message and "unknown field `bogus`" in message


def test_paths_are_relative_to_the_file_and_expand_variables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path / "credentials"))
    (tmp_path / "credentials").mkdir()
    _write(tmp_path, "{ mode: 'client' }", "credentials/zenoh.json5")
    folder = tmp_path / "etc"
    folder.mkdir()
    _write(folder, "{ mode: 'peer' }", "peer.json5")
    path = _write(folder, MINIMAL + "[state]\ndir = 'state'\n[zenoh_files]\n"
                  "controller = '${CREDENTIALS_DIRECTORY}/zenoh.json5'\n"
                  "sim-base = 'peer.json5'\n")
    deployment = check(path)
    assert deployment.state.dir == str(folder / "state")
    assert deployment.zenoh_for("controller").config_file == str(tmp_path / "credentials" /
                                                                "zenoh.json5")
    assert deployment.zenoh_for("sim-base") == ZenohConfig(
        listen=["tcp/127.0.0.1:7447"], config_file=str(folder / "peer.json5"))


def test_the_deployment_derives_each_nodes_configuration() -> None:
    sim = load(ROOT / "config" / "sim.toml")
    node = sim.wiring()
    assert (node.robot, node.sim, node.drivers, node.mode) == ("sim", True, ("sim-base",),
                                                              "lockstep")
    assert sim.sim_base().robot == "sim"
    specs = agent_specs(sim.controller)
    approach, turn = specs["approach"], specs["turn"]
    assert approach.n_states == Discretiser().n_states and approach.n_actions == 4
    assert approach.goal_states == Discretiser().approach_goal_states()
    assert (turn.n_states, turn.seed) == (N_TURN_STATES, 1)
    assert approach.params == task_params("sspql", alpha=0.8, gamma=0.8, epsilon=0.1)
    assert approach.params["kappa"] == SSPQL_PARAMS["kappa"]  # the task's, not the bare default
    approach.build()  # the registry accepts it
    robot = load(ROOT / "config" / "robot.toml").wiring()
    assert (robot.sim, robot.mode, robot.drivers) == (False, "realtime",
                                                      ("can-base", "sonar", "camera"))


def test_the_file_overrides_single_learner_parameters_and_the_guard(tmp_path: Path) -> None:
    path = tmp_path / "deploy.toml"
    path.write_text(MINIMAL + "[controller.guard]\nstop_range = 0.3\n"
                    "[controller.approach]\nparams = { kappa = 1.0 }\n")
    deployment = load(path)
    assert deployment.controller.guard.stop_range == 0.3
    specs = agent_specs(deployment.controller)
    assert specs["approach"].params == task_params("sspql", kappa=1.0)
    assert specs["turn"].params == task_params("sspql")


def test_config_check_command_exit_codes(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    good = ROOT / "config" / "sim.toml"
    bad = _write(tmp_path, MINIMAL + "[state]\nsnapshot_every = 0\n")
    assert main(["check", str(good)]) == 0
    assert "sim.toml: OK (robot 'sim'; nodes: controller, sim-base" in capsys.readouterr().out
    assert main(["check", str(good), str(bad)]) == 1
    captured = capsys.readouterr()
    assert f"{bad}: state: StateConfig.snapshot_every must be >= 1, got 0" in captured.err
    # ...and through the real entry point, without starting anything.
    result = subprocess.run(  # noqa: S603
        [sys.executable, "-m", "sspql.cli", "config", "check", str(bad)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )
    assert result.returncode == 1 and "snapshot_every must be >= 1" in result.stderr


@pytest.mark.parametrize(
    ("value", "message"),
    [(0.0, "must be positive, got 0.0"), (-2.0, "must be positive, got -2.0"),
     (math.inf, "must be finite, got inf"), (math.nan, "must be finite, got nan")],
)
def test_configs_whose_fields_must_all_be_positive_name_the_field(
    value: float, message: str
) -> None:
    """One check (``runtime.validation.check_fields_positive``) serves the controller's
    and the drivers' configs whose fields must all be positive."""
    for make, field in ((GuardConfig, "stop_range"), (PerceptionConfig, "gate"),
                        (LimitsConfig, "max_angular")):
        with pytest.raises(ValueError, match=rf"{make.__name__}\.{field} {message}"):
            make(**{field: value})


# -- what a deployment needs besides a valid file (sspql.preflight) ------------------------


@pytest.mark.parametrize(
    ("text", "expected", "driver"),
    [
        (HARDWARE + "[drivers.can_base.bus]\nbitrate = -5\n",
         "drivers.can_base.bus: CanBusConfig.bitrate must be in [0, 1000000], got -5",
         ("can_base", CanBaseConfig)),
        (HARDWARE + "[drivers.can_base.bus]\ninterface = 'nosuchbus'\n",
         "drivers.can_base.bus: CanBusConfig.interface 'nosuchbus' is not a python-can "
         "interface (expected one of: canalystii, ", ("can_base", CanBaseConfig)),
        (HARDWARE + "[drivers.sonar]\nbaud = 0\n",
         "drivers.sonar: SonarDriverConfig.baud must be positive, got 0",
         ("sonar", SonarDriverConfig)),
        (HARDWARE.replace("127.0.0.1:7447\"]\n[zenoh.default]", "127.0.0.1:99999\"]\n"
                          "[zenoh.default]"),
         "zenoh.controller: Zenoh endpoint 'tcp/127.0.0.1:99999': port 99999 is outside "
         "1..65535", None),
    ],
    ids=["bitrate", "interface", "baud", "port"],
)
def test_values_the_drivers_would_choke_on_are_refused_at_load(
    tmp_path: Path, text: str, expected: str, driver: tuple[str, type[msgspec.Struct]] | None,
    capsys: pytest.CaptureFixture[str],
) -> None:
    message = _refused(tmp_path, text)
    assert expected in message and "\n" not in message
    if driver is not None:  # the driver's process refuses it too, before opening anything
        section, _ = driver
        with pytest.raises(SystemExit):
            driver_main([DRIVER_NODES[section], "--config", str(tmp_path / "deploy.toml")])
        assert expected in capsys.readouterr().err


def test_a_dbc_that_is_missing_or_not_a_dbc_is_refused(tmp_path: Path) -> None:
    assert "drivers.can_base.dbc: " in _refused(tmp_path, HARDWARE.replace(
        "[drivers.can_base]", "[drivers.can_base]\ndbc = 'absent.dbc'"))
    _write(tmp_path, "this is not a DBC\n", "odrive.dbc")
    message = _refused(tmp_path, HARDWARE.replace("[drivers.can_base]",
                                                  "[drivers.can_base]\ndbc = 'odrive.dbc'"))
    assert f"drivers.can_base.dbc: {tmp_path / 'odrive.dbc'}: not a DBC file" in message
    shutil.copy(DEFAULT_DBC, tmp_path / "odrive.dbc")  # a copy of the shipped one is fine
    assert check(tmp_path / "deploy.toml").drivers.can_base is not None


def _node_credentials(tmp_path: Path, password: str, dictionary: str = "") -> str:
    """A deployment whose controller authenticates with ``password`` (and optionally names
    a ``dictionary_file``, as a router's file does)."""
    usrpwd = {"user": "controller", "password": password}
    if dictionary:
        usrpwd["dictionary_file"] = dictionary
    _write(tmp_path, json.dumps({"transport": {"auth": {"usrpwd": usrpwd}}}), "controller.json5")
    return MINIMAL + "[zenoh_files]\ncontroller = 'controller.json5'\n"


def test_example_credentials_are_refused_wherever_access_control_is_on(tmp_path: Path) -> None:
    shipped = tmp_path / "acl.json5"
    shutil.copy(ROOT / "config" / "zenoh" / "acl" / "controller.json5", shipped)
    message = _refused(tmp_path, MINIMAL + f"[zenoh_files]\ncontroller = '{shipped}'\n")
    assert ("Zenoh file of node controller: " in message
            and "the password of user 'controller' is the shipped example "
                "'CHANGE-ME-controller': set a real one" in message)
    check(_write(tmp_path, _node_credentials(tmp_path, "a-real-secret")))
    credentials = tmp_path / "credentials.txt"
    text = _node_credentials(tmp_path, "a-real-secret", str(credentials))
    assert f"credentials file {credentials}: No such file or directory" in _refused(
        tmp_path, text)
    shutil.copy(ROOT / "config" / "zenoh" / "credentials.example.txt", credentials)
    assert (f"{credentials}:1: the password of user 'controller' is the shipped example"
            in _refused(tmp_path, text))
    credentials.write_text("controller:s3cret\nbase\n")
    assert f"{credentials}:2: not a user:password line" in _refused(tmp_path, text)
    credentials.write_text("controller:s3cret\n\nbase:an0ther\n")
    check(tmp_path / "deploy.toml")


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)  # noqa: S603 S607


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_tls_files_must_exist_parse_and_match(tmp_path: Path) -> None:
    for name in ("ca", "other"):
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                 "-nodes", "-keyout", str(tmp_path / f"{name}.key"), "-out",
                 str(tmp_path / f"{name}.pem"), "-days", "1", "-subj", f"/CN={name}")

    def tls(ca: str, certificate: str, key: str) -> str:
        files = {"root_ca_certificate": str(tmp_path / ca),
                 "connect_certificate": str(tmp_path / certificate),
                 "connect_private_key": str(tmp_path / key)}
        _write(tmp_path, json.dumps({"transport": {"link": {"tls": files}}}), "tls.json5")
        return MINIMAL + "[zenoh_files]\ncontroller = 'tls.json5'\n"

    check(_write(tmp_path, tls("ca.pem", "other.pem", "other.key")))
    assert (f"transport.link.tls.root_ca_certificate: no such file {tmp_path / 'absent.pem'}"
            in _refused(tmp_path, tls("absent.pem", "other.pem", "other.key")))
    (tmp_path / "garbage.pem").write_text("-----BEGIN CERTIFICATE-----\nnot base64\n")
    assert (f"transport.link.tls.root_ca_certificate {tmp_path / 'garbage.pem'}: not PEM"
            in _refused(tmp_path, tls("garbage.pem", "other.pem", "other.key")))
    message = _refused(tmp_path, tls("ca.pem", "other.pem", "ca.key"))
    assert (f"transport.link.tls.connect_certificate {tmp_path / 'other.pem'} with "
            f"connect_private_key {tmp_path / 'ca.key'}: not PEM, or the certificate and key "
            "do not match" in message and "\n" not in message)


def test_devices_reports_each_absent_device_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, HARDWARE.replace("[drivers.can_base]", "[drivers.sonar]\n"
                  "port = 'sonar.tty'\n[drivers.camera]\nsource = 'file'\n"
                  "device = 'camera.frame'\n[drivers.can_base]\n"
                  "bus = { interface = 'socketcan', channel = 'lo' }"))
    (tmp_path / "sonar.tty").symlink_to(tmp_path / "pts-gone")  # a stale udev-style link
    assert main(["check", str(path)]) == 0  # without --devices nothing is looked for
    capsys.readouterr()
    assert main(["check", "--devices", str(path)]) == 1
    sonar, camera = capsys.readouterr().err.splitlines()  # the CAN interface (here the
    # loopback interface's /sys entry) is present
    assert sonar.startswith(f"{path}: drivers.sonar.port: sonar serial port {tmp_path}/")
    assert sonar.endswith(" is absent") or sonar.endswith(" is a link to nothing)")
    assert camera == (f"{path}: drivers.camera.device: camera frame file "
                      f"{tmp_path / 'camera.frame'} is absent")
    (tmp_path / "pts-gone").touch()
    (tmp_path / "camera.frame").touch()
    assert main(["check", "--devices", str(path)]) == 0
    assert "devices present: CAN interface lo, sonar serial port" in capsys.readouterr().out
    path.write_text(path.read_text().replace("'lo'", "'can9'"))
    assert main(["check", "--devices", str(path)]) == 1
    assert capsys.readouterr().err == (f"{path}: drivers.can_base.bus: CAN interface can9 is "
                                       "absent (no /sys/class/net/can9)\n")
