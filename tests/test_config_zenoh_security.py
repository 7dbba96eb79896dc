"""The Zenoh security examples: only the controller's credentials move the base (ACL), and
mutual TLS admits only nodes with a certificate of the deployment's CA."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh
from support.processes import ROOT
from support.waiting import wait_for

from interfaces.codec import decode, encode
from interfaces.keys import Keys
from interfaces.messages import CmdVel, Odometry, SonarScan
from interfaces.session import ZenohConfig, is_loopback, loopback, open_session
from runtime.processes import free_port
from sim.base_node import SimBaseConfig, run_sim_base

ZENOH = ROOT / "config" / "zenoh"
KEYS = Keys("robot1")
DEADLINE_S = 10.0


@contextmanager
def _router(file: Path, port: int, **overrides: object) -> Iterator[zenoh.Session]:
    """A router from one of the example files, on 127.0.0.1:``port``, in this process."""
    config = zenoh.Config.from_file(str(file))
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    for key, value in overrides.items():
        config.insert_json5(key, json.dumps(value))
    with zenoh.open(config) as router:
        yield router


def _client(port: int, credentials: str) -> zenoh.Session:
    """A node's session the way a deployment opens it: its credentials file via
    ``zenoh_files`` (ZenohConfig.config_file), a client of the local router."""
    return open_session(ZenohConfig(mode="client", connect=[loopback(port)],
                                    config_file=str(ZENOH / "acl" / f"{credentials}.json5")))


class Base:
    """What the base driver does with cmd_vel, plus a marker subscription for ordering."""

    def __init__(self, session: zenoh.Session) -> None:
        self.commands: list[float] = []
        self.markers = 0
        self._lock = threading.Lock()
        self._subscribers = [
            session.declare_subscriber(KEYS.cmd_vel, self._on_cmd_vel),
            session.declare_subscriber(KEYS.sonar_ranges, self._on_marker),
        ]

    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.commands.append(decode(sample.payload.to_bytes(), CmdVel).linear)

    def _on_marker(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.markers += 1


def _drive(session: zenoh.Session, linear: float, count: int = 3) -> None:
    for _ in range(count):
        session.put(KEYS.cmd_vel, encode(CmdVel(linear=linear, angular=0.0)))


def _marker(session: zenoh.Session) -> None:
    """A sample the sender may publish: it reaches the base after every earlier sample of the
    same session (one link, one priority: FIFO), so once it arrived, a cmd_vel sent before it
    either arrived too or was refused."""
    scan = SonarScan(ranges=[1.0], ages=[0.0], valid=[True], max_range=4.0, stamp=0.0)
    session.put(KEYS.sonar_ranges, encode(scan))


def _attack(port: int, base: Base, intruder: str) -> None:
    """``intruder`` (a node that is not the controller) sends cmd_vel, then a marker."""
    before = base.markers
    with _client(port, intruder) as session:
        marker = session.declare_publisher(KEYS.sonar_ranges)
        wait_for(lambda: marker.matching_status, DEADLINE_S, "the marker route", interval=0.01)
        _drive(session, 0.4)
        _marker(session)
        wait_for(lambda: base.markers > before, DEADLINE_S, "the intruder's marker", interval=0.01)


def _controller_drives(port: int, base: Base) -> None:
    with _client(port, "controller") as session:
        publisher = session.declare_publisher(KEYS.cmd_vel)
        wait_for(lambda: publisher.matching_status,
                 DEADLINE_S, "the cmd_vel route to the base", interval=0.01)
        for _ in range(3):
            publisher.put(encode(CmdVel(linear=0.1, angular=0.0)))
        wait_for(lambda: base.commands.count(0.1) == 3,
                 DEADLINE_S, "the controller's commands", interval=0.01)


def test_acl_only_the_controller_moves_the_base() -> None:
    port = free_port()
    credentials = str(ZENOH / "credentials.example.txt")
    with (
        _router(ZENOH / "router-acl.json5", port,
                **{"transport/auth/usrpwd/dictionary_file": credentials}),
        _client(port, "base") as base_session,
    ):
        base = Base(base_session)
        _attack(port, base, "sonar")  # a genuine node, but not the controller
        _controller_drives(port, base)
        _attack(port, base, "camera")
        assert base.commands == [0.1, 0.1, 0.1]  # only the controller's samples arrived


def test_without_the_acl_the_same_intruder_would_move_the_base() -> None:
    """The control experiment: the refusal above is the ACL's doing, not the test's."""
    port = free_port()
    credentials = str(ZENOH / "credentials.example.txt")
    with (
        _router(ZENOH / "router-acl.json5", port, **{
            "transport/auth/usrpwd/dictionary_file": credentials,
            "access_control/enabled": False,
        }),
        _client(port, "base") as base_session,
    ):
        base = Base(base_session)
        _attack(port, base, "sonar")
        assert base.commands == [0.4, 0.4, 0.4]


def test_acl_with_the_simulated_base_only_the_controller_makes_it_move() -> None:
    """The same, end to end: the real simulated base node (real time) behind the ACL router,
    watched through its odometry by a viewer."""
    port = free_port()
    credentials = str(ZENOH / "credentials.example.txt")
    odometry: list[Odometry] = []
    stop = threading.Event()
    with (
        _router(ZENOH / "router-acl.json5", port,
                **{"transport/auth/usrpwd/dictionary_file": credentials}),
        _client(port, "viewer") as viewer,
    ):
        viewer.declare_subscriber(
            KEYS.odom, lambda s: odometry.append(decode(s.payload.to_bytes(), Odometry)))
        base_session = ZenohConfig(mode="client", connect=[loopback(port)],
                                   config_file=str(ZENOH / "acl" / "base.json5"))
        base = threading.Thread(target=run_sim_base, args=(
            SimBaseConfig(robot=KEYS.robot, mode="realtime"), base_session), kwargs={"stop": stop})
        base.start()
        try:
            wait_for(lambda: len(odometry) >= 3, DEADLINE_S, "the base's odometry", interval=0.01)
            with _client(port, "sonar") as intruder:  # a genuine node, but not the controller
                seen = len(odometry)
                while len(odometry) < seen + 15:  # 1.5 s of base ticks under its commands
                    intruder.put(KEYS.cmd_vel, encode(CmdVel(linear=0.3, angular=0.0)))
                    time.sleep(0.05)
                assert all(o.linear == 0.0 for o in odometry[seen:])
                assert {(o.x, o.y) for o in odometry[seen:]} == {(odometry[0].x, odometry[0].y)}
            with _client(port, "controller") as controller:
                deadline = time.monotonic() + DEADLINE_S
                while not odometry[-1].linear > 0.0:
                    assert time.monotonic() < deadline, "the controller's command did not arrive"
                    controller.put(KEYS.cmd_vel, encode(CmdVel(linear=0.3, angular=0.0)))
                    time.sleep(0.05)
        finally:
            stop.set()
            base.join(timeout=10)
        assert not base.is_alive()


@pytest.mark.parametrize("password", ["wrong", None])
def test_a_session_without_valid_credentials_is_refused(
    tmp_path: Path, password: str | None
) -> None:
    port = free_port()
    credentials = str(ZENOH / "credentials.example.txt")
    file = tmp_path / "intruder.json5"
    auth = {} if password is None else {"usrpwd": {"user": "controller", "password": password}}
    file.write_text(json.dumps({"transport": {"auth": auth}}))
    with (
        _router(ZENOH / "router-acl.json5", port,
                **{"transport/auth/usrpwd/dictionary_file": credentials}),
        pytest.raises(zenoh.ZError, match="Unable to connect"),
    ):
        open_session(ZenohConfig(mode="client", connect=[loopback(port)], config_file=str(file)))


@pytest.mark.parametrize("file", sorted(ZENOH.rglob("*.json5")),
                         ids=lambda p: str(p.relative_to(ZENOH)))
def test_every_zenoh_example_is_valid_and_stays_on_loopback(file: Path) -> None:
    config = zenoh.Config.from_file(str(file))  # Zenoh refuses unknown keys and bad values
    for key in ("listen/endpoints", "connect/endpoints"):
        endpoints = json.loads(config.get_json(key))
        for endpoint in endpoints if isinstance(endpoints, list) else []:
            assert is_loopback(endpoint), f"{file.name}: {key} has {endpoint}"
    if "acl" not in file.parts:  # a whole node or router configuration, not credentials only
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("scouting/gossip/enabled")) is False


def _contract_keys() -> dict[str, str]:
    """Every key of :class:`Keys` for one robot (node-named ones for a sample node)."""
    keys: dict[str, str] = {}
    for name, member in vars(Keys).items():
        if isinstance(member, property):
            keys[name] = getattr(KEYS, name)
    for name in ("fault", "status", "alive"):
        if hasattr(KEYS, name):
            keys[name] = getattr(KEYS, name)("can-base")
    return keys


def test_acl_rules_cover_every_key_of_the_contract_and_keep_cmd_vel_apart() -> None:
    config = zenoh.Config.from_file(str(ZENOH / "router-acl.json5"))
    rules = {rule["id"]: rule for rule in json.loads(config.get_json("access_control/rules"))}
    readings = [zenoh.KeyExpr(k) for k in rules["readings-node"]["key_exprs"]]
    for name, key in _contract_keys().items():
        covered = any(rule.includes(zenoh.KeyExpr(key)) for rule in readings)
        if name == "root":
            continue
        assert covered == (name != "cmd_vel"), f"{name} ({key}) covered={covered}"
    for rule_id in ("cmd_vel-publish", "cmd_vel-subscribe", "cmd_vel-deliver"):
        assert rules[rule_id]["key_exprs"] == ["sspql/@v1/*/base/cmd_vel"]


# ------------------------------------------------------------------------------ mutual TLS


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True)  # noqa: S603 S607


def _certificates(directory: Path) -> None:
    """A CA, a router certificate for localhost and a controller certificate; plus a key
    pair signed by another CA (an intruder's)."""
    for ca in ("ca", "rogue-ca"):
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                 "-nodes", "-keyout", str(directory / f"{ca}.key"), "-out",
                 str(directory / f"{ca}.pem"), "-days", "2", "-subj", f"/CN=sspql {ca}")
    extensions = directory / "ext.cnf"
    extensions.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
    for name, ca in (("router", "ca"), ("controller", "ca"), ("rogue", "rogue-ca")):
        key, csr = directory / f"{name}.key", directory / f"{name}.csr"
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(directory / f"{ca}.pem"),
                 "-CAkey", str(directory / f"{ca}.key"), "-CAcreateserial", "-out",
                 str(directory / f"{name}.pem"), "-days", "2", "-extfile", str(extensions))


def _tls_client(directory: Path, port: int, identity: str | None) -> zenoh.Session:
    """A session from client-mtls.json5 with ``identity``'s certificate (None: no certificate)."""
    config = zenoh.Config.from_file(str(ZENOH / "client-mtls.json5"))
    config.insert_json5("connect/endpoints", json.dumps([f"tls/localhost:{port}"]))
    tls = {"root_ca_certificate": str(directory / "ca.pem"), "enable_mtls": identity is not None,
           "verify_name_on_connect": True}
    if identity is not None:
        tls |= {"connect_private_key": str(directory / f"{identity}.key"),
                "connect_certificate": str(directory / f"{identity}.pem")}
    config.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(config)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_mutual_tls_admits_only_certificates_of_the_deployment_ca(tmp_path: Path) -> None:
    _certificates(tmp_path)
    port = free_port()
    config = zenoh.Config.from_file(str(ZENOH / "router-mtls.json5"))
    config.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    config.insert_json5("transport/link/tls", json.dumps({
        "root_ca_certificate": str(tmp_path / "ca.pem"),
        "listen_private_key": str(tmp_path / "router.key"),
        "listen_certificate": str(tmp_path / "router.pem"),
        "enable_mtls": True,
    }))
    received: list[bytes] = []
    with zenoh.open(config) as router:
        router.declare_subscriber(KEYS.estop, lambda s: received.append(s.payload.to_bytes()))
        with _tls_client(tmp_path, port, "controller") as controller:
            publisher = controller.declare_publisher(KEYS.estop)
            wait_for(lambda: publisher.matching_status,
                     DEADLINE_S, "the route to the router", interval=0.01)
            publisher.put(b"hello")
            wait_for(lambda: received == [b"hello"],
                     DEADLINE_S, "the controller's sample", interval=0.01)
        for identity in (None, "rogue"):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                _tls_client(tmp_path, port, identity)
