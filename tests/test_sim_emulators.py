"""The wire-level emulators on their own: ODrive firmware behaviour, the SLCAN adapter, and
the HIL world driven by the real drivers' protocol cores in one process."""

from __future__ import annotations

import math
import os
import time
import uuid
from pathlib import Path

import can
import pytest

from drivers.camera_config import CameraDriverConfig
from drivers.can_base import CanBase, CanBaseConfig, CanBusConfig
from drivers.frames import FrameFileSource
from drivers.odrive import AXIS_ERROR_ESTOP_REQUESTED, AxisState, CanSimpleCodec, Cmd
from drivers.sonar import SonarRingReader
from drivers.sonar_config import SonarDriverConfig
from interfaces.messages import CmdVel
from sim.emulators.hil import HardwareConfig, HilWorld
from sim.emulators.odrive import AXIS_ERROR_INVALID_STATE, OdriveAxis, OdrivePair
from sim.emulators.slcan import SlcanPty
from sim.scene import SceneConfig

CODEC = CanSimpleCodec()


def test_motor_is_first_order_in_closed_loop_and_coasts_when_idle() -> None:
    axis = OdriveAxis(node_id=0, tau=0.05, idle_tau=0.15)
    axis.apply(Cmd.SET_AXIS_STATE, {"Axis_Requested_State": 8})
    axis.apply(Cmd.SET_INPUT_VEL, {"Input_Vel": 2.0, "Input_Torque_FF": 0.0})
    for _ in range(50):  # one time constant in 1 ms steps
        axis.advance(0.001)
    assert axis.velocity == pytest.approx(2.0 * (1 - math.exp(-1)), rel=1e-6)
    axis.apply(Cmd.SET_AXIS_STATE, {"Axis_Requested_State": 1})
    for _ in range(150):
        axis.advance(0.001)
    assert axis.velocity == pytest.approx(2.0 * (1 - math.exp(-1)) * math.exp(-1), rel=1e-6)
    assert axis.position > 0


def test_errors_disarm_until_cleared() -> None:
    axis = OdriveAxis(node_id=0, tau=0.05, idle_tau=0.15)
    axis.apply(Cmd.ESTOP, {})
    assert axis.error == AXIS_ERROR_ESTOP_REQUESTED and axis.state == AxisState.IDLE
    axis.apply(Cmd.SET_AXIS_STATE, {"Axis_Requested_State": 8})  # refused while in error
    assert axis.state == AxisState.IDLE and axis.error & AXIS_ERROR_INVALID_STATE
    axis.apply(Cmd.CLEAR_ERRORS, {})
    axis.apply(Cmd.SET_AXIS_STATE, {"Axis_Requested_State": 8})
    assert axis.error == 0 and axis.state == AxisState.CLOSED_LOOP_CONTROL


def test_periodic_frames_at_firmware_rates() -> None:
    channel = f"emu-{uuid.uuid4().hex}"
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        pair = OdrivePair(emulator_bus, (3, 4))
        for step in range(1000):  # 1 s in 1 ms steps, synthetic time
            pair.advance(step * 0.001)
        counts: dict[tuple[int, Cmd], int] = {}
        while (frame := listener.recv(timeout=0.0)) is not None:
            decoded = CODEC.decode(frame)
            key = (decoded.node_id, decoded.cmd)
            counts[key] = counts.get(key, 0) + 1
        assert counts == {
            (3, Cmd.GET_ENCODER_ESTIMATES): 100,
            (4, Cmd.GET_ENCODER_ESTIMATES): 100,
            (3, Cmd.HEARTBEAT): 10,
            (4, Cmd.HEARTBEAT): 10,
        }
    finally:
        emulator_bus.shutdown()
        listener.shutdown()


def exchange(device: SlcanPty, slave: int, line: bytes, frames: list[can.Message]) -> bytes:
    """Write ``line`` as the driver would, let the adapter process it (frames it decodes
    go to ``frames``) and return its answer."""
    os.write(slave, line)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        frame = device.recv(timeout=0.01)
        if frame is not None:
            frames.append(frame)
        try:
            answer = os.read(slave, 256)
        except BlockingIOError:
            continue
        if answer:
            return answer
    return b""


def test_slcan_adapter_protocol(tmp_path: Path) -> None:
    device = SlcanPty(link=tmp_path / "ttyCAN")
    slave = os.open(tmp_path / "ttyCAN", os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        device.send(CODEC.encode(0, Cmd.HEARTBEAT, Axis_Error=0, Axis_State=1,
                                 Motor_Error_Flag=0, Encoder_Error_Flag=0,
                                 Controller_Error_Flag=0, Trajectory_Done_Flag=0))  # fmt: skip
        assert device.dropped_frames == 1  # channel closed: nothing reaches the driver
        frames: list[can.Message] = []
        assert exchange(device, slave, b"S6\r", frames) == b"\r"
        assert exchange(device, slave, b"O\r", frames) == b"\r" and device.channel_open
        assert exchange(device, slave, b"V\r", frames) == b"V1013\r"
        assert exchange(device, slave, b"t02D8000020C00000803E\r", frames) == b"z\r"
        assert exchange(device, slave, b"t02D9\r", frames) == b"\a"  # dlc 9
        assert exchange(device, slave, b"t02D4AB\r", frames) == b"\a"  # 1 byte for dlc 4
        assert exchange(device, slave, b"?\r", frames) == b"\a"
        assert device.malformed_lines == 3
        (frame,) = frames
        assert frame.arbitration_id == 0x02D and not frame.is_extended_id
        assert bytes(frame.data) == bytes.fromhex("000020c00000803e")
        device.send(CODEC.encode(1, Cmd.GET_ENCODER_ESTIMATES, Pos_Estimate=1.0,
                                 Vel_Estimate=0.0))  # fmt: skip
        assert os.read(slave, 64) == b"t02980000803F00000000\r"  # 1.0 turns, 0 turns/s
        assert exchange(device, slave, b"C\r", frames) == b"\r" and not device.channel_open
    finally:
        os.close(slave)
        device.shutdown()
    assert not (tmp_path / "ttyCAN").exists()


def hardware(tmp_path: Path) -> HardwareConfig:
    return HardwareConfig(
        can_base=CanBaseConfig(
            bus=CanBusConfig(
                interface="slcan",
                channel=str(tmp_path / "can.tty"),
                options={"sleep_after_open": 0},
            )
        ),  # fmt: skip
        sonar=SonarDriverConfig(port=str(tmp_path / "sonar.tty")),
        camera=CameraDriverConfig(source="file", device=str(tmp_path / "camera.frame")),
    )


def test_hil_world_moves_by_the_wheels_and_feeds_every_driver(tmp_path: Path) -> None:
    config = hardware(tmp_path)
    world = HilWorld(config, scene=SceneConfig(scenarios=("b",)), seed=4)
    bus = base = None
    sonar = SonarRingReader(config.sonar)
    frames = FrameFileSource(config.camera.device)
    try:
        start = world.world.robot
        bus = config.can_base.bus.open()
        base = CanBase(config.can_base, bus)
        base.start(time.monotonic())
        scans, seqs = 0, []
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            now = time.monotonic()
            world.step(now)
            # not 0: python-can's slcan returns None at each "z" acknowledgement line
            base.receive(0.002, time.monotonic)
            base.command(CmdVel(0.2, 0.0), now)
            base.step(now)
            scans += sonar.poll(0.0, time.monotonic) is not None
            frame = frames.read(0.0)
            if frame is not None:
                seqs.append(frame.seq)
        odometry = base.odometry(time.monotonic())
        assert odometry is not None and base.fault is None
        moved = math.hypot(world.world.robot.x - start.x, world.world.robot.y - start.y)
        assert 0.15 < odometry.x < 0.3  # 1.5 s at 0.2 m/s, less the ramp
        assert moved == pytest.approx(odometry.x, rel=0.25)  # the world's slip and bias
        assert scans >= 10 and len(seqs) >= 10 and seqs == sorted(seqs)
    finally:
        if base is not None:
            base.stop()
        if bus is not None:
            bus.shutdown()
        sonar.close()
        world.close()
    assert not (tmp_path / "can.tty").exists() and not (tmp_path / "camera.frame").exists()
