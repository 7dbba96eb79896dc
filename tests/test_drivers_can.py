"""CAN base driver: DBC layout, kinematics, safety, and bad frames, against the ODrive emulator.

Driver and emulator share one python-can ``virtual`` channel and a synthetic clock, so every
scenario is deterministic and runs in milliseconds; the SLCAN pseudo-terminal (the HIL
transport) is exercised in its own tests at the end.
"""

from __future__ import annotations

import errno
import math
import socket
import struct
import time
import uuid
from collections.abc import Iterator

import can
import cantools
import pytest
from support.odrive import OdriveAdapter
from support.processes import ROOT
from support.waiting import wait_for

from drivers.can_base import CanBase, CanBaseConfig, CanBusConfig, LimitsConfig, SafetyConfig
from drivers.kinematics import DiffDrive, DiffDriveConfig, OdometryIntegrator
from drivers.odrive import (
    AXIS_ERROR_ESTOP_REQUESTED,
    DEFAULT_DBC,
    AxisState,
    CanSimpleCodec,
    Cmd,
    arbitration_id,
)
from interfaces.messages import CmdVel, EStop, Fault
from sim.emulators.odrive import OdrivePair

REFERENCE_DBC = ROOT.parent / "shared" / "reference" / "odrive-cansimple.dbc"
PERIOD = 0.01


# -- DBC -----------------------------------------------------------------------------------


def test_set_input_vel_matches_the_published_check_vector() -> None:
    frame = CanSimpleCodec().encode(1, Cmd.SET_INPUT_VEL, Input_Vel=-2.5, Input_Torque_FF=0.25)
    assert frame.arbitration_id == 0x02D
    assert not frame.is_extended_id
    assert bytes(frame.data) == bytes.fromhex("00 00 20 c0 00 00 80 3e")


def test_ids_are_node_shifted_by_five_bits() -> None:
    assert arbitration_id(0, Cmd.HEARTBEAT) == 0x001
    assert arbitration_id(3, Cmd.CLEAR_ERRORS) == 3 << 5 | 0x018
    with pytest.raises(ValueError, match="node_id"):
        arbitration_id(64, Cmd.ESTOP)


@pytest.mark.skipif(not REFERENCE_DBC.is_file(), reason="ODrive's reference DBC not present")
def test_dbc_agrees_with_odrives_own_dbc() -> None:
    """Every message both DBCs define has the same id and length, and each signal the same
    start, byte order and type; a frame ours encodes decodes to the same values with theirs."""
    ours = cantools.database.load_file(str(DEFAULT_DBC))
    theirs = cantools.database.load_file(str(REFERENCE_DBC))
    assert isinstance(ours, cantools.database.can.Database)
    assert isinstance(theirs, cantools.database.can.Database)
    reference_ids = {message.frame_id for message in theirs.messages}
    shared = [message for message in ours.messages if message.frame_id in reference_ids]
    # Estop and Clear_Errors are in ODrive's protocol table but not in its DBC
    assert {m.frame_id for m in ours.messages} - reference_ids == {0x002, 0x018}
    assert len(shared) == 5
    sample = {
        "Input_Vel": -2.5,
        "Input_Torque_FF": 0.25,
        "Pos_Estimate": 12.75,
        "Vel_Estimate": -3.5,
        "Axis_Requested_State": 8,
        "Control_Mode": 2,
        "Input_Mode": 1,
        "Axis_Error": 0x800,
        "Axis_State": 8,
    }
    for message in shared:
        reference = theirs.get_message_by_frame_id(message.frame_id)
        assert message.length == reference.length, message.name
        values = {}
        for signal in message.signals:
            values[signal.name] = sample.get(signal.name, 0)
            try:
                ref = reference.get_signal_by_name(signal.name)
            except KeyError:
                continue  # heartbeat flag bytes: ODrive's DBC folds them into Axis_State
            assert (signal.start, signal.byte_order, signal.is_float) == (
                ref.start,
                ref.byte_order,
                ref.is_float,
            ), f"{message.name}.{signal.name}"
        decoded = reference.decode(message.encode(values), decode_choices=False)
        assert isinstance(decoded, dict)
        for name, value in decoded.items():
            assert value == pytest.approx(values[name]), f"{message.name}.{name}"


# -- kinematics ----------------------------------------------------------------------------


def test_kinematics_round_trip_and_signs() -> None:
    drive = DiffDrive(DiffDriveConfig(wheel_radius=0.05, track=0.3, gear_ratio=4.0))
    left, right = drive.motor_velocities(0.2, 0.5)
    # a metre of ground per 2*pi*0.05/4 m per motor turn; the right motor is mirrored
    metres_per_turn = 2 * math.pi * 0.05 / 4
    assert left == pytest.approx((0.2 - 0.075) / metres_per_turn)
    assert right == pytest.approx(-(0.2 + 0.075) / metres_per_turn)
    assert drive.body_velocity(left, right) == pytest.approx((0.2, 0.5))
    with pytest.raises(ValueError, match="left_direction"):
        DiffDriveConfig(left_direction=0)
    with pytest.raises(ValueError, match="track"):
        DiffDriveConfig(track=-1.0)


def test_odometry_integrates_a_quarter_circle() -> None:
    drive = DiffDrive(DiffDriveConfig())
    odometry = OdometryIntegrator(drive)
    left_rate, right_rate = drive.motor_velocities(0.5 * math.pi / 2, math.pi / 2)  # r = 0.5 m
    for step in range(101):  # 1 s in 10 ms updates: a quarter turn
        odometry.update(left_rate * step / 100, right_rate * step / 100)
    assert (odometry.x, odometry.y, odometry.theta) == pytest.approx(
        (0.5, 0.5, math.pi / 2), abs=1e-9
    )


# -- driver against the emulator on a virtual bus ------------------------------------------


class Rig:
    """CanBase and OdrivePair on one virtual channel, advanced together in 10 ms steps."""

    def __init__(self, config: CanBaseConfig | None = None) -> None:
        channel = f"test-{uuid.uuid4().hex}"
        self.driver_bus = can.Bus(interface="virtual", channel=channel)
        self.emulator_bus = can.Bus(interface="virtual", channel=channel)
        self.config = config or CanBaseConfig()
        self.faults: list[Fault] = []
        self.base = CanBase(self.config, self.driver_bus, on_fault=self.faults.append)
        self.odrive = OdrivePair(self.emulator_bus, (self.config.left_node, self.config.right_node))
        self.left = self.odrive.axis(self.config.left_node)
        self.right = self.odrive.axis(self.config.right_node)
        self.now = 0.0

    def run(self, seconds: float, command: CmdVel | None = None) -> None:
        """Advance ``seconds``; send ``command`` every step if given (a 100 Hz controller)."""
        for _ in range(round(seconds / PERIOD)):
            self.now += PERIOD
            self.odrive.advance(self.now)
            self.base.receive(0.0, lambda: self.now)
            if command is not None:
                self.base.command(command, self.now)
            self.base.step(self.now)
            self.odrive.drain()

    def close(self) -> None:
        self.driver_bus.shutdown()
        self.emulator_bus.shutdown()


@pytest.fixture
def rig() -> Iterator[Rig]:
    rig = Rig()
    try:
        rig.base.start(rig.now)
        rig.odrive.drain()
        yield rig
    finally:
        rig.close()


def test_drives_forward_and_odometry_follows(rig: Rig) -> None:
    assert rig.left.state == rig.right.state == AxisState.CLOSED_LOOP_CONTROL
    rig.run(2.0, CmdVel(0.2, 0.0))
    odom = rig.base.odometry(rig.now)
    assert odom is not None
    assert odom.linear == pytest.approx(0.2, rel=1e-3)
    # 2 s at 0.2 m/s less the 0.2 s ramp (1 m/s²) and the motors' 50 ms lag
    assert 0.33 < odom.x < 0.39
    assert abs(odom.y) < 1e-4 and abs(odom.theta) < 1e-4
    assert rig.left.input_vel > 0 > rig.right.input_vel  # the right motor is mirrored
    assert rig.faults == [] and rig.base.stats.malformed_frames == 0


def test_speed_and_acceleration_limits(rig: Rig) -> None:
    limits = rig.config.limits
    rig.run(PERIOD, CmdVel(5.0, 0.0))
    first, _ = rig.base.drive.body_velocity(rig.left.input_vel, rig.right.input_vel)
    assert first == pytest.approx(limits.max_linear_accel * PERIOD, rel=1e-3)
    rig.run(2.0, CmdVel(5.0, 20.0))
    linear, angular = rig.base.drive.body_velocity(rig.left.input_vel, rig.right.input_vel)
    assert abs(linear) <= limits.max_linear + 1e-6
    assert abs(angular) <= limits.max_angular + 1e-6
    assert max(abs(rig.left.input_vel), abs(rig.right.input_vel)) <= (
        limits.max_motor_velocity + 1e-5
    )


def test_deadman_zeroes_then_idles_then_rearms_on_command(rig: Rig) -> None:
    safety = rig.config.safety
    rig.run(1.0, CmdVel(0.3, 0.0))
    rig.run(safety.deadman_timeout + 2 * PERIOD)
    assert rig.left.input_vel == rig.right.input_vel == 0.0
    assert rig.left.state == AxisState.CLOSED_LOOP_CONTROL
    rig.run(safety.idle_after)
    assert rig.left.state == rig.right.state == AxisState.IDLE
    assert not rig.base.armed
    rig.run(0.5, CmdVel(0.1, 0.0))
    assert rig.left.state == rig.right.state == AxisState.CLOSED_LOOP_CONTROL
    assert rig.left.input_vel > 0
    assert rig.faults == []


def test_estop_stops_refuses_and_release_rearms(rig: Rig) -> None:
    rig.run(1.0, CmdVel(0.3, 0.0))
    rig.base.set_estop(EStop(engaged=True, reason="test"), rig.now)
    rig.odrive.drain()
    assert rig.left.error & AXIS_ERROR_ESTOP_REQUESTED
    assert rig.left.state == AxisState.IDLE
    rig.run(1.0, CmdVel(0.3, 0.0))
    assert rig.base.stats.refused_commands >= 100
    assert abs(rig.left.velocity) < 1e-2  # coasting down, not driven
    assert rig.faults == []  # the e-stop's own axis error is expected, not a fault
    rig.base.set_estop(EStop(engaged=False), rig.now)
    rig.run(0.5, CmdVel(0.2, 0.0))
    assert rig.left.error == 0 and rig.left.state == AxisState.CLOSED_LOOP_CONTROL
    assert rig.left.input_vel > 0 and rig.faults == []


def test_silent_controller_stops_both_wheels_and_needs_rearm(rig: Rig) -> None:
    rig.run(1.0, CmdVel(0.3, 0.0))
    rig.right.silent = True
    rig.run(rig.config.safety.heartbeat_timeout + 0.1, CmdVel(0.3, 0.0))
    assert [f.active for f in rig.faults] == [True]
    assert "right axis (node 1) silent" in rig.faults[0].message
    assert rig.left.input_vel == 0.0 and rig.left.state == AxisState.IDLE  # the other wheel
    rig.right.silent = False
    rig.run(0.5, CmdVel(0.3, 0.0))
    assert [f.active for f in rig.faults] == [True, False]
    assert rig.left.state == AxisState.IDLE  # recovered, but not re-armed by itself
    rig.base.set_estop(EStop(engaged=False), rig.now)
    rig.run(0.5, CmdVel(0.3, 0.0))
    assert rig.left.state == rig.right.state == AxisState.CLOSED_LOOP_CONTROL
    assert rig.left.input_vel > 0


def test_axis_error_faults_and_clear_errors_recovers(rig: Rig) -> None:
    rig.run(1.0, CmdVel(0.3, 0.0))
    rig.left.fail(0x40)  # MOTOR_FAILED
    rig.run(0.2, CmdVel(0.3, 0.0))
    assert rig.faults[0].active and "axis error 0x40" in rig.faults[0].message
    assert rig.right.input_vel == 0.0 and rig.right.state == AxisState.IDLE
    rig.run(rig.config.safety.recovery_interval + 0.3)
    assert rig.left.error == 0  # Clear_Errors reached the axis
    assert [f.active for f in rig.faults] == [True, False]


def test_bad_frames_are_counted_and_ignored(rig: Rig) -> None:
    rig.run(0.5, CmdVel(0.2, 0.0))
    before = rig.base.odometry(rig.now)
    stats = rig.base.stats
    unknown, malformed, errors = stats.unknown_frames, stats.malformed_frames, stats.error_frames
    junk = [
        can.Message(arbitration_id=0x1F, is_extended_id=False, data=b"\x00" * 8),  # cmd 0x1f
        can.Message(
            arbitration_id=arbitration_id(9, Cmd.HEARTBEAT), is_extended_id=False, data=bytes(8)
        ),  # another node
        can.Message(arbitration_id=0x1234567, is_extended_id=True, data=b"\x01"),
        can.Message(
            arbitration_id=arbitration_id(0, Cmd.GET_ENCODER_ESTIMATES),
            is_extended_id=False,
            data=b"\x00\x01",
        ),  # short
        can.Message(
            arbitration_id=arbitration_id(0, Cmd.HEARTBEAT), is_extended_id=False, data=b""
        ),  # empty heartbeat
        can.Message(is_error_frame=True),
        can.Message(
            arbitration_id=arbitration_id(0, Cmd.HEARTBEAT), is_extended_id=False,
            is_remote_frame=True,
        ),  # a request, no data: found by fuzzing (it raised KeyError in the receive thread)
        *(
            can.Message(
                arbitration_id=arbitration_id(1, Cmd.GET_ENCODER_ESTIMATES),
                is_extended_id=False, data=struct.pack("<ff", value, 0.0),
            )
            for value in (math.nan, math.inf)
        ),  # non-finite positions: they made the odometry NaN, or raised in math.remainder
    ]  # fmt: skip
    for frame in junk:
        rig.base.handle(frame, rig.now)
    assert stats.unknown_frames - unknown == 4
    assert stats.malformed_frames - malformed == 4
    assert stats.error_frames - errors == 1
    assert rig.base.odometry(rig.now) == before
    rig.run(0.5, CmdVel(0.2, 0.0))
    assert rig.faults == [] and rig.left.input_vel > 0


class FlakyBus(can.BusABC):
    """A bus whose every receive and send fails, like an unplugged adapter."""

    def __init__(self) -> None:
        super().__init__(channel="flaky")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("adapter gone")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("adapter gone")


def test_bus_errors_are_counted_never_raised() -> None:
    bus = FlakyBus()
    faults: list[Fault] = []
    base = CanBase(CanBaseConfig(), bus, on_fault=faults.append)
    try:
        base.start(0.0)
        assert base.receive(0.0, lambda: 0.0) == 0
        base.command(CmdVel(0.2, 0.0), 0.01)
        base.step(1.0)
        assert base.stats.bus_errors == 1
        assert base.stats.send_errors >= 8 and base.stats.frames_out == 0
        assert faults and "silent" in faults[0].message  # nothing heard: the watchdog trips
    finally:
        bus.shutdown()


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="must differ"):
        CanBaseConfig(left_node=1, right_node=1)
    with pytest.raises(ValueError, match="max_linear"):
        LimitsConfig(max_linear=0.0)
    with pytest.raises(ValueError, match="heartbeat_timeout"):
        SafetyConfig(heartbeat_timeout=-1.0)


# -- across processes: SLCAN on a pseudo-terminal ------------------------------------------


def test_slcan_pty_carries_frames_both_ways_through_python_cans_slcan() -> None:
    emulator = OdriveAdapter()
    config = CanBaseConfig(
        bus=CanBusConfig(
            interface="slcan", channel=emulator.device.path, options={"sleep_after_open": 0}
        )
    )
    bus = config.bus.open()
    try:
        wait_for(lambda: emulator.device.channel_open, 2.0, "the adapter's channel open",
                 interval=0.005)
        assert emulator.device.bitrate_command == "S6"  # 500 kbit/s, from the config
        base = CanBase(config, bus)
        base.start(time.monotonic())
        deadline = time.monotonic() + 0.6
        while time.monotonic() < deadline:
            base.receive(0.01, time.monotonic)
            base.command(CmdVel(0.2, 0.0), time.monotonic())
            base.step(time.monotonic())
        emulator.noise(b"t12\rT1\rxyzzy\rt0298" + b"ZZ" * 8 + b"\r")  # line noise from the adapter
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            base.receive(0.01, time.monotonic)
            base.command(CmdVel(0.2, 0.0), time.monotonic())
        odom = base.odometry(time.monotonic())
        assert odom is not None and odom.linear == pytest.approx(0.2, abs=0.02)
        assert base.stats.bus_errors >= 2  # python-can's slcan parser raised; we went on
        assert base.stats.frames_in > 100  # 100 Hz encoders x 2 axes for 0.9 s
        assert emulator.odrive.axis(0).state == AxisState.CLOSED_LOOP_CONTROL
        base.stop()
    finally:
        bus.shutdown()
        emulator.close()
    assert emulator.device.malformed_lines == 0  # everything the driver sent parsed


def test_bus_from_python_cans_own_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    """Empty interface and channel: python-can's environment (or can.conf) decides."""
    channel = f"env-{uuid.uuid4().hex}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    bus = CanBusConfig(interface="", channel="", bitrate=0).open()
    other = can.Bus(interface="virtual", channel=channel)
    try:
        bus.send(CanSimpleCodec().encode(1, Cmd.CLEAR_ERRORS))
        frame = other.recv(timeout=1.0)
        assert frame is not None and frame.arbitration_id == 0x038
    finally:
        bus.shutdown()
        other.shutdown()


def _socketcan_absent() -> bool:
    """Whether this kernel lacks SocketCAN (creating a CAN socket: EAFNOSUPPORT)."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as error:
        return error.errno == errno.EAFNOSUPPORT
    return False


@pytest.mark.skipif(not _socketcan_absent(), reason="this machine has SocketCAN")
def test_an_absent_socketcan_is_named_as_such() -> None:
    with pytest.raises(OSError, match=r"\[Errno 97\] .*: SocketCAN is absent on this machine"):
        CanBusConfig(interface="socketcan", channel="can0").open()
