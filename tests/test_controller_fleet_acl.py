"""Only fleet members' controllers may publish transitions: a real intruder session with valid
credentials of another node (or another member) is refused by the router's ACL."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh
from support.fleet import FLEET, client, learn, member, pump_until, router, steps
from support.waiting import wait_for

from controller.fleet import keys
from controller.fleet.acl import ROUTER_ACL, access_control, fleet_router_config, write_credentials
from controller.fleet.member import FleetMember
from controller.fleet.messages import VERSION, SharedStep, TransitionBatch, encode
from interfaces.keys import Keys
from interfaces.session import loopback
from runtime.processes import free_port

DEADLINE_S = 10.0
FAKE = TransitionBatch(VERSION, FLEET.name, "ra", 1, [SharedStep(0, 5, 1, 9.0, 6, True)] * 8)
"""A sound batch claiming to be ra's first: only the ACL can tell it is not."""


class Markers:
    """Samples on a key the intruder may publish, seen by the member's own session: once the
    intruder's marker arrived, its earlier transition batch arrived too or was refused."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.count = 0
        self._lock = threading.Lock()
        self.subscriber = session.declare_subscriber(key, self._seen)

    def _seen(self, _sample: zenoh.Sample) -> None:
        with self._lock:
            self.count += 1


def _intrude(port: int, credentials: Path, marker_key: str, victim: FleetMember,
             markers: Markers) -> None:
    """Publish :data:`FAKE` under ra's key with ``credentials``, then a marker."""
    before = markers.count
    with client(port, str(credentials)) as intruder:
        publisher = intruder.declare_publisher(marker_key)
        wait_for(lambda: bool(getattr(publisher.matching_status, "matching", False)),
                 DEADLINE_S, "the marker's route", interval=0.005)
        intruder.put(keys.transitions("ra"), encode(FAKE))
        publisher.put(b"marker")
        wait_for(lambda: markers.count > before, DEADLINE_S, "the intruder's marker",
                 interval=0.005)
    victim.pump(time.monotonic())


@pytest.mark.parametrize("acl", [True, False], ids=["acl", "without-acl"])
def test_only_a_members_controller_publishes_its_transitions(tmp_path: Path, acl: bool) -> None:
    port = free_port()
    files = write_credentials(tmp_path, ["ra", "rb"], extra=("sonar", "viewer"))
    config = fleet_router_config(["ra", "rb"], loopback(port), str(files["dictionary"]),
                                 "router-password")
    if not acl:  # the control experiment: the refusal below is the ACL's doing
        config.insert_json5("access_control/enabled", "false")
    with (
        router(port, config),
        member("ra", port, config_file=str(files["ra-controller"])) as a,
        member("rb", port, config_file=str(files["rb-controller"])) as b,
    ):
        sonar_marker = Keys("rb").sonar_ranges
        markers = Markers(b.session, sonar_marker)
        _intrude(port, files["sonar"], sonar_marker, b, markers)  # a genuine node, not a member
        if not acl:
            assert b.stats.absorbed == {"ra": 8}  # validation alone cannot tell
            return
        state_marker = Keys("rb").controller_state
        state_markers = Markers(b.session, state_marker)
        _intrude(port, files["rb-controller"], state_marker, b, state_markers)  # a member,
        assert b.stats.absorbed == {}  # but under another member's key
        learn(a, steps(0, 5))  # the genuine member's transitions pass the same router
        pump_until([a, b], lambda: b.stats.absorbed.get("ra") == 5, "ra's transitions")
        assert b.stats.duplicates == 0 and b.stats.dropped == {}
        assert a.stats.absorbed == {}


def test_a_fleet_session_without_credentials_is_refused(tmp_path: Path) -> None:
    port = free_port()
    files = write_credentials(tmp_path, ["ra"])
    config = fleet_router_config(["ra"], loopback(port), str(files["dictionary"]), "pw")
    with router(port, config), pytest.raises(zenoh.ZError, match="Unable to connect"):
        client(port)
    assert oct(files["ra-controller"].stat().st_mode & 0o777) == "0o600"


def test_the_shipped_fleet_router_is_what_the_generator_makes() -> None:
    shipped = zenoh.Config.from_file(str(ROUTER_ACL.parent / "router-fleet.json5"))
    base = json.loads(zenoh.Config.from_file(str(ROUTER_ACL)).get_json("access_control"))
    generated = access_control(["robot1", "robot2", "robot3"], base)
    normalised = zenoh.Config.from_file(str(ROUTER_ACL))  # as Zenoh reads it (defaults filled)
    normalised.insert_json5("access_control", json.dumps(generated))
    assert shipped.get_json("access_control") == normalised.get_json("access_control")
    rules = {rule["id"]: rule for rule in generated["rules"]}
    assert rules["fleet-robot2-publish"]["key_exprs"] == [keys.transitions("robot2"),
                                                          keys.snapshot("robot2")]
    readings = [zenoh.KeyExpr(k) for k in rules["readings-node"]["key_exprs"]]
    assert not any(r.intersects(zenoh.KeyExpr(keys.TRANSITIONS_ALL)) for r in readings)
