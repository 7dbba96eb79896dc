"""The three drivers as Zenoh nodes, in-process: what goes on the wire and what comes back.

Each driver runs under :func:`drivers.runner.run_driver` on its own thread against its
emulator; the test's Zenoh session listens on a free loopback port and plays the controller.
"""

from __future__ import annotations

import queue
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import can
import pytest
import zenoh
from support.waiting import wait_for

from drivers.camera import CameraDriver
from drivers.camera_config import CameraDriverConfig
from drivers.can_base import CanBaseConfig, CanBaseDriver, CanBusConfig
from drivers.lifecycle import State
from drivers.odrive import AXIS_ERROR_ESTOP_REQUESTED
from drivers.runner import DriverComponent, run_driver
from drivers.sonar import SonarDriver
from drivers.sonar_config import SonarDriverConfig
from interfaces.codec import decode, encode
from interfaces.keys import Keys
from interfaces.messages import (
    N_SONARS,
    BlobList,
    CmdVel,
    EStop,
    Fault,
    Message,
    NodeStatus,
    Odometry,
    SonarGeometry,
    SonarScan,
)
from interfaces.session import ZenohConfig, loopback, open_session
from sim.emulators.camera_source import CameraEmulator
from sim.emulators.odrive import OdrivePair
from sim.emulators.sonar_ring import SonarRingPty
from sim.render import FrameRenderer
from sim.world import SCENARIOS, Pose, World

KEYS = Keys("nodetest")
M = TypeVar("M", bound=Message)


@contextmanager
def running(
    component: DriverComponent, name: str, port: int
) -> Iterator[tuple[zenoh.Session, list[State]]]:
    """The driver node on a thread, connected to a session that listens on ``port``."""
    stop = threading.Event()
    final: list[State] = []
    with open_session(ZenohConfig(listen=[loopback(port)])) as session:
        thread = threading.Thread(
            target=lambda: final.append(
                run_driver(
                    component, ZenohConfig(connect=[loopback(port)]), KEYS, name, stop=stop,
                    retry_s=0.2,
                )
            ),
            daemon=True,
        )  # fmt: skip
        thread.start()
        try:
            yield session, final
        finally:
            stop.set()
            thread.join(timeout=10)
    assert not thread.is_alive()


def collect(session: zenoh.Session, key: str, kind: type[M]) -> queue.Queue[M]:
    """Decoded samples on ``key`` (the subscriber lives as long as the session)."""
    samples: queue.Queue[M] = queue.Queue()
    session.declare_subscriber(key, lambda s: samples.put(decode(s.payload.to_bytes(), kind)))
    return samples


def first(samples: queue.Queue[M], match: Callable[[M], bool], timeout: float = 5.0) -> M:
    """The first sample satisfying ``match`` within ``timeout`` s (else the test fails)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            sample = samples.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            break
        if match(sample):
            return sample
    pytest.fail("no matching sample in time")


class OdriveThread:
    """The ODrive pair on a virtual channel, served in real time on its own thread."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.odrive = OdrivePair(self.bus, (0, 1))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self.bus.recv(timeout=0.001)
            while frame is not None:
                self.odrive.handle(frame)
                frame = self.bus.recv(timeout=0.0)
            self.odrive.advance(time.monotonic())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.shutdown()


def test_can_base_node_drives_reports_faults_and_obeys_estop(loopback_port: int) -> None:
    channel = f"node-{uuid.uuid4().hex}"
    emulator = OdriveThread(channel)
    config = CanBaseConfig(bus=CanBusConfig(interface="virtual", channel=channel))
    try:
        with running(CanBaseDriver(config, KEYS), "can-base", loopback_port) as (session, _):
            odometry = collect(session, KEYS.odom, Odometry)
            faults = collect(session, KEYS.fault("can-base"), Fault)
            commands = session.declare_publisher(KEYS.cmd_vel)

            def driving() -> bool:
                commands.put(encode(CmdVel(0.2, 0.0)))
                time.sleep(0.02)
                return not odometry.empty() and odometry.queue[-1].x > 0.05

            wait_for(driving, 5.0, "the base driving", interval=0.01)
            emulator.odrive.axis(1).silent = True
            fault = first(faults, lambda f: f.active)
            assert "right axis (node 1) silent" in fault.message
            assert emulator.odrive.axis(0).input_vel == 0.0  # the other wheel stopped
            emulator.odrive.axis(1).silent = False
            first(faults, lambda f: not f.active)
            session.put(KEYS.estop, encode(EStop(engaged=True, reason="test")))
            wait_for(lambda: bool(emulator.odrive.axis(0).error & AXIS_ERROR_ESTOP_REQUESTED), 5.0,
                     "the e-stop on the axis", interval=0.01)
            session.put(KEYS.estop, encode(EStop(engaged=False)))
            # released: re-armed, driving again
            wait_for(driving, 5.0, "the base driving again", interval=0.01)
    finally:
        emulator.close()


def test_can_base_node_retries_a_missing_bus(loopback_port: int, tmp_path: Path) -> None:
    """No adapter: configure fails, the node stays up, reports it and keeps retrying."""
    config = CanBaseConfig(
        bus=CanBusConfig(interface="slcan", channel=str(tmp_path / "no-adapter"))
    )
    with running(CanBaseDriver(config, KEYS), "can-base", loopback_port) as (session, final):
        status = collect(session, KEYS.status("can-base"), NodeStatus)
        report = first(status, lambda s: s.state.startswith("unconfigured"))
        assert "no bus" in report.state
    assert final == [State.FINALIZED]


def test_sonar_node_publishes_scans_and_answers_geometry(loopback_port: int) -> None:
    config = SonarDriverConfig()
    ring = SonarRingPty(config.geometry())
    scan = SonarScan(
        ranges=[1.0] * N_SONARS, ages=[0.0] * N_SONARS, valid=[True] * N_SONARS,
        max_range=5.0, stamp=0.0,
    )  # fmt: skip
    driver = SonarDriver(SonarDriverConfig(port=ring.path), KEYS)
    try:
        with running(driver, "sonar", loopback_port) as (session, _):
            scans = collect(session, KEYS.sonar_ranges, SonarScan)
            deadline = time.monotonic() + 5.0
            while scans.empty() and time.monotonic() < deadline:
                ring.send_scan(scan, 0)
                time.sleep(0.05)
            got = first(scans, lambda s: all(s.valid))
            assert got.ranges == [1.0] * N_SONARS
            replies = list(session.get(KEYS.sonar_geometry, timeout=5.0))
            assert replies and replies[0].ok is not None
            geometry = decode(replies[0].ok.payload.to_bytes(), SonarGeometry)
            assert geometry == config.geometry()
    finally:
        ring.close()


def test_camera_node_publishes_blobs_of_emulated_frames(loopback_port: int, tmp_path: Path) -> None:
    world = World(seed=0)
    scenario = SCENARIOS["a"]
    world.reset(robot=Pose(1.2, 1.6, 0.3), box=scenario.box, goal=scenario.goal)  # sees both
    emulator = CameraEmulator(tmp_path / "camera.frame", FrameRenderer(seed=0))
    driver = CameraDriver(CameraDriverConfig(source="file", device=str(emulator.path)), KEYS)
    try:
        with running(driver, "camera", loopback_port) as (session, _):
            blobs = collect(session, KEYS.camera_blobs, BlobList)
            deadline = time.monotonic() + 5.0
            while blobs.empty() and time.monotonic() < deadline:
                emulator.publish(world, time.monotonic())
                time.sleep(0.05)
            seen = first(blobs, lambda b: True)
            assert {blob.colour for blob in seen.blobs} == {"box", "goal"}
    finally:
        emulator.close()
