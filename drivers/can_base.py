"""Differential-drive base on two ODrive axes speaking CAN Simple (firmware 0.5.x).

:class:`CanBase` is the protocol and safety core: it takes any python-can bus, turns
``CmdVel`` into ``Set_Input_Vel`` frames, integrates ``Get_Encoder_Estimates`` into
``Odometry`` and watches the heartbeats. It never sleeps and takes the time as an argument, so
tests run it against the ODrive emulator on a ``virtual`` bus with a synthetic clock.

Bus set-up is python-can's own: ``can.Bus(interface=..., channel=..., bitrate=..., **options)``
from :class:`CanBusConfig` (an empty ``interface`` or ``channel`` falls back to python-can's
configuration files and ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``). On the robot:
``interface = "socketcan"``, ``channel = "can0"``. For the hardware-in-the-loop run there is no
SocketCAN and python-can's ``virtual`` bus stays inside one process, so the ODrive emulator
plays a USB-CAN adapter instead: it speaks the SLCAN ASCII protocol on a pseudo-terminal and
this driver opens ``interface = "slcan"``, ``channel = "<pty slave path>"`` with
``options = {sleep_after_open = 0}`` (a pty needs no USB settle time). A serial adapter's
channel may be a udev link (``/dev/serial/by-id/...``): it is followed afresh each time the
bus is (re)opened, and slcan writes count as failed only when bytes were left unsent
(:mod:`drivers.slcan`).

Safety, whatever the controller does:
- speed limits (body and per motor) and acceleration limits on every command;
- deadman: no ``cmd_vel`` within ``deadman_timeout`` -> velocity 0 at once, then after
  ``idle_after`` more seconds both axes idle; the next ``cmd_vel`` re-arms them;
- e-stop: the ODrive ``Estop`` frame to both axes, zero velocity until released; releasing is
  the command that clears errors and re-arms;
- heartbeat watchdog: an axis silent for ``heartbeat_timeout``, reporting an axis error or
  leaving closed loop stops *both* wheels and raises a :class:`~interfaces.messages.Fault`;
  ``Clear_Errors`` is retried every ``recovery_interval`` and the fault clears once both axes
  are healthy, but the base re-arms only when commanded (an e-stop release);
- bus errors, error frames, malformed and unknown frames are counted and logged, never fatal.
"""

from __future__ import annotations

import errno
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import can
import msgspec
from can.interfaces import VALID_INTERFACES

from drivers.devices import device_node
from drivers.kinematics import DiffDrive, DiffDriveConfig, OdometryIntegrator
from drivers.odrive import (
    AXIS_ERROR_ESTOP_REQUESTED,
    DEFAULT_DBC,
    AxisState,
    CanSimpleCodec,
    Cmd,
    ControlMode,
    InputMode,
    MalformedFrame,
    UnknownFrame,
)
from drivers.runner import (
    Device,
    driver_main,
    resolve_path,
)
from drivers.safety import Deadman
from drivers.slcan import SlcanBus
from interfaces.keys import Keys
from interfaces.messages import CmdVel, EStop, Fault, Odometry
from runtime.node import DropLog, Event, Node, Received
from runtime.validation import check_fields_positive, check_range

log = logging.getLogger(__name__)

BusOption = str | int | float | bool

SEND_TIMEOUT_S = 0.05
"""Longest a frame may wait for room in the adapter (s); a send that is not out by then is
counted as failed."""

_BUS_ERRORS = (can.CanError, ValueError, LookupError, OSError)
"""What python-can buses raise on a failing adapter or a garbled line: counted, never fatal."""

SERIAL_INTERFACES = frozenset({"slcan", "serial", "robotell", "seeedstudio"})
"""python-can interfaces whose channel is a serial device path."""

MAX_BITRATE = 1_000_000
"""Classic CAN's highest bit rate (bit/s)."""


class CanBusConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """python-can bus parameters; ``options`` are passed to ``can.Bus`` as keyword arguments.

    ``interface``: one of python-can's (``can.interfaces.VALID_INTERFACES``); ``bitrate`` in
    bit/s, 0 (like an empty ``interface`` or ``channel``) leaves it to python-can's
    configuration.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 500_000
    options: dict[str, BusOption] = {}

    def __post_init__(self) -> None:
        if self.interface and self.interface not in VALID_INTERFACES:
            raise ValueError(
                f"CanBusConfig.interface {self.interface!r} is not a python-can interface "
                f"(expected one of: {', '.join(sorted(VALID_INTERFACES))})"
            )
        check_range("CanBusConfig.bitrate", self.bitrate, 0, MAX_BITRATE)

    def open(self) -> can.BusABC:
        """Open the bus through python-can (its config files fill what is left empty here).

        A serial adapter's channel is followed to its device node now, at each open
        (:func:`drivers.devices.device_node`: a ``/dev/serial/by-id/...`` link may point at
        another node after a replug); ``slcan`` opens :class:`drivers.slcan.SlcanBus`.
        SocketCAN's "[Errno 97] Address family not supported" is re-raised saying what it
        means: this machine's kernel has no SocketCAN.
        """
        given: dict[str, object] = {
            "interface": self.interface or None,
            "channel": self.channel or None,
            "bitrate": self.bitrate or None,
            **self.options,
        }
        present = {key: value for key, value in given.items() if value is not None}
        config = dict(can.util.load_config(config=present))
        interface = config.pop("interface")
        if interface in SERIAL_INTERFACES and config.get("channel"):
            config["channel"] = _serial_channel(str(config["channel"]))
        if interface == "slcan":
            return SlcanBus(**config)
        try:
            return can.Bus(interface=interface, ignore_config=True, **config)
        except OSError as error:
            if error.errno != errno.EAFNOSUPPORT:
                raise
            raise OSError(
                error.errno,
                f"{error.strerror}: SocketCAN is absent on this machine (no CAN support in its "
                f"kernel: load the can and can_raw modules, or choose another python-can "
                f"interface than {interface!r} in bus.interface)",
            ) from error


def _serial_channel(channel: str) -> str:
    """A serial channel with its device path followed to today's node (python-can's
    ``PATH@BAUD`` form keeps its baud rate)."""
    path, at, baud = channel.partition("@")
    return device_node(path) + at + baud


class LimitsConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Speed (m/s, rad/s, motor turns/s) and acceleration (m/s², rad/s²) limits."""

    max_linear: float = 0.5
    max_angular: float = 2.0
    max_linear_accel: float = 1.0
    max_angular_accel: float = 6.0
    max_motor_velocity: float = 10.0

    def __post_init__(self) -> None:
        check_fields_positive(self)


class SafetyConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Timeouts of the deadman and the heartbeat watchdog (s)."""

    deadman_timeout: float = 0.5
    idle_after: float = 2.0
    heartbeat_timeout: float = 0.35
    arm_grace: float = 0.25
    recovery_interval: float = 1.0

    def __post_init__(self) -> None:
        check_fields_positive(self)


class CanBaseConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything the CAN base driver needs; ``dbc`` empty means the DBC shipped in this package.

    ``bus_reset_s``: bus errors with no frame received for this long reopen the bus.
    """

    bus: CanBusConfig = CanBusConfig()
    dbc: str = ""
    left_node: int = 0
    right_node: int = 1
    input_mode: Literal["passthrough", "vel_ramp"] = "passthrough"
    kinematics: DiffDriveConfig = DiffDriveConfig()
    limits: LimitsConfig = LimitsConfig()
    safety: SafetyConfig = SafetyConfig()
    control_rate: float = 50.0
    odometry_rate: float = 20.0
    bus_reset_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("left_node", "right_node"):
            if not 0 <= getattr(self, name) <= 63:
                raise ValueError(f"CanBaseConfig.{name} must be in 0..63")
        if self.left_node == self.right_node:
            raise ValueError("CanBaseConfig.left_node and right_node must differ")
        if not (self.control_rate > 0 and self.odometry_rate > 0):
            raise ValueError("CanBaseConfig rates must be positive")

    def hardware(self) -> Device | None:
        """The local device the bus opens, if it has one: a SocketCAN network interface or a
        serial adapter's tty (None for virtual, network and vendor-library buses)."""
        interface, channel = self.bus.interface, self.bus.channel
        if not channel:
            return None
        if interface == "socketcan":
            return Device(f"CAN interface {channel}", f"/sys/class/net/{channel}")
        if interface in SERIAL_INTERFACES:
            return Device(f"CAN adapter ({interface}) {channel}", channel)
        return None

    def resolved(self, base: Path) -> CanBaseConfig:
        """This config with its paths (a serial adapter's channel, the DBC) relative to
        ``base``, the deployment file's folder (see :func:`~drivers.runner.resolve_path`)."""
        bus = self.bus
        if bus.interface in SERIAL_INTERFACES:  # the channel is a device path
            bus = msgspec.structs.replace(bus, channel=resolve_path(bus.channel, base))
        return msgspec.structs.replace(self, bus=bus, dbc=resolve_path(self.dbc, base))


@dataclass
class AxisStatus:
    """What the base last heard from one axis (times on the caller's clock, s)."""

    node_id: int
    name: str
    last_heartbeat: float | None = None
    error: int = 0
    state: int = int(AxisState.UNDEFINED)
    position: float | None = None
    velocity: float = 0.0
    fresh_position: bool = False


@dataclass
class CanStats:
    """Counters the node logs; every bad thing on the bus ends up in one of them."""

    frames_in: int = 0
    frames_out: int = 0
    unknown_frames: int = 0
    malformed_frames: int = 0
    error_frames: int = 0
    bus_errors: int = 0
    send_errors: int = 0
    commands: int = 0
    refused_commands: int = 0
    faults: int = 0


class CanBase:
    """Two ODrive axes as a differential-drive base: commands out, odometry and faults in."""

    def __init__(
        self,
        config: CanBaseConfig,
        bus: can.BusABC,
        *,
        on_fault: Callable[[Fault], None] | None = None,
        codec: CanSimpleCodec | None = None,
        source: str = "can-base",
    ) -> None:
        self.config = config
        self.bus = bus
        self.codec = codec or CanSimpleCodec(config.dbc or DEFAULT_DBC)
        self.drive = DiffDrive(config.kinematics)
        self.odometry_integrator = OdometryIntegrator(self.drive)
        self.left = AxisStatus(config.left_node, "left")
        self.right = AxisStatus(config.right_node, "right")
        self._axes = {config.left_node: self.left, config.right_node: self.right}
        self.stats = CanStats()
        self.drops = DropLog(log)  # rate-limited warnings about ignored frames
        self.on_fault = on_fault or (lambda fault: None)
        self.source = source
        self.armed = False
        self.estopped = False
        self.fault: str | None = None
        self.latched = False  # after an e-stop or a fault only an e-stop release re-arms
        self._lock = threading.RLock()
        self.deadman = Deadman(
            config.safety.deadman_timeout,
            config.limits.max_linear,
            config.limits.max_angular,
            logger=log,
        )
        self._sent = (0.0, 0.0)
        self._last_write: float | None = None
        self._stopped_at: float | None = None
        self._armed_at = 0.0
        self._last_recovery = -math.inf

    # -- commands (any thread) ------------------------------------------------------------

    def start(self, now: float) -> None:
        """Clear errors, select velocity control and arm both axes (lifecycle activate)."""
        with self._lock:
            self._arm(now)

    def stop(self) -> None:
        """Zero velocity and idle both axes (lifecycle deactivate, shutdown)."""
        with self._lock:
            self.deadman.shutdown()
            self._halt()
            self._set_state(AxisState.IDLE)
            self.armed = False

    def command(self, cmd: CmdVel, now: float) -> None:
        """Take a velocity command; refused while latched (e-stop, fault); re-arms after deadman."""
        with self._lock:
            self.stats.commands += 1
            if self.latched:
                self.stats.refused_commands += 1
                return
            self.deadman.accept(cmd, now)
            self._stopped_at = None
            if not self.armed:
                self._arm(now)
            self._write(now)

    def set_estop(self, message: EStop, now: float) -> None:
        """Engage (Estop frame to both axes, zero velocity) or release (clear errors, re-arm)."""
        with self._lock:
            self.deadman.estop(message)
            if message.engaged:
                self.estopped = self.latched = True
                self.armed = False
                self._halt()
                for axis in (self.left, self.right):
                    self._send(self.codec.encode(axis.node_id, Cmd.ESTOP))
                return
            self.estopped = False
            if self.fault is not None:
                log.warning("e-stop released but not re-arming: %s", self.fault)
                return
            self.latched = False
            if not self.armed:
                log.info("e-stop released: re-arming")
                self._arm(now)

    # -- the bus (driver thread) ----------------------------------------------------------

    def receive(self, timeout: float, now: Callable[[], float]) -> int:
        """Wait up to ``timeout`` s for a frame, then drain the queue; returns frames handled.

        What a bus raises (python-can's errors, a serial error under slcan, the ValueError or
        IndexError of python-can's slcan parser on a garbled line) is counted and logged, then
        the call returns.
        """
        handled = 0
        wait: float = timeout
        while handled < 1000:
            try:
                frame = self.bus.recv(timeout=wait)
            except _BUS_ERRORS as error:
                self.stats.bus_errors += 1
                log.warning("CAN receive error (%d so far): %s", self.stats.bus_errors, error)
                return handled
            if frame is None:
                return handled
            self.handle(frame, now())
            handled += 1
            wait = 0.0
        return handled

    def handle(self, frame: can.Message, now: float) -> None:
        """Apply one received frame: heartbeats and encoder estimates of our two axes."""
        with self._lock:
            self.stats.frames_in += 1
            if frame.is_error_frame:
                self.stats.error_frames += 1
                return
            try:
                decoded = self.codec.decode(frame)
            except UnknownFrame as error:
                self.stats.unknown_frames += 1
                self.drops.record("unknown CAN frames", str(error))
                return
            except MalformedFrame as error:
                self.stats.malformed_frames += 1
                self.drops.record("malformed CAN frames", str(error))
                return
            axis = self._axes.get(decoded.node_id)
            telemetry = decoded.cmd in (Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES)
            if axis is None or not telemetry or frame.is_remote_frame:  # a request carries no data
                self.stats.unknown_frames += 1
                self.drops.record(
                    "unknown CAN frames", f"{decoded.cmd.name} of node {decoded.node_id}"
                )
                return
            if decoded.cmd is Cmd.HEARTBEAT:
                axis.last_heartbeat = now
                axis.error = int(decoded.signals["Axis_Error"])
                axis.state = int(decoded.signals["Axis_State"])
            else:
                axis.position = decoded.signals["Pos_Estimate"]
                axis.velocity = decoded.signals["Vel_Estimate"]
                axis.fresh_position = True
                self._integrate()

    def step(self, now: float) -> None:
        """The periodic cycle: watchdog, deadman, fault recovery, ramped velocity write."""
        with self._lock:
            self._watchdog(now)
            if self.fault is not None:
                self._recover(now)
                return
            if not self.armed:
                return
            self._write(now)

    def odometry(self, now: float) -> Odometry | None:
        """The dead-reckoned pose and measured velocity, once both encoders have reported."""
        with self._lock:
            if self.left.position is None or self.right.position is None:
                return None
            linear, angular = self.drive.body_velocity(self.left.velocity, self.right.velocity)
            odo = self.odometry_integrator
            return Odometry(
                x=odo.x, y=odo.y, theta=odo.theta, linear=linear, angular=angular, stamp=now
            )

    # -- internals (lock held) ------------------------------------------------------------

    def _arm(self, now: float) -> None:
        mode = InputMode.VEL_RAMP if self.config.input_mode == "vel_ramp" else InputMode.PASSTHROUGH
        for axis in (self.left, self.right):
            self._send(self.codec.encode(axis.node_id, Cmd.CLEAR_ERRORS))
            self._send(
                self.codec.encode(
                    axis.node_id,
                    Cmd.SET_CONTROLLER_MODE,
                    Control_Mode=int(ControlMode.VELOCITY),
                    Input_Mode=int(mode),
                )
            )
        self._set_state(AxisState.CLOSED_LOOP_CONTROL)
        self._sent = (0.0, 0.0)
        self._last_write = now
        self._armed_at = now
        self._stopped_at = None
        self.armed = True

    def _halt(self) -> None:
        self._sent = (0.0, 0.0)
        self._send_velocities(0.0, 0.0)

    def _set_state(self, state: AxisState) -> None:
        for axis in (self.left, self.right):
            self._send(
                self.codec.encode(axis.node_id, Cmd.SET_AXIS_STATE, Axis_Requested_State=int(state))
            )

    def _write(self, now: float) -> None:
        """Send what the deadman allows, after acceleration and per-motor speed limits.

        A halt (deadman, e-stop) is zero at once, not ramped; after ``idle_after`` s of it the
        axes are idled (and the next command re-arms them).
        """
        applied = self.deadman.apply(now)
        if applied.halted:
            if self._stopped_at is None:
                self._stopped_at = now
                self._halt()
            elif now - self._stopped_at >= self.config.safety.idle_after:
                log.info("idling both axes: %s", applied.halted)
                self._set_state(AxisState.IDLE)
                self.armed = False
            return
        limits = self.config.limits
        linear, angular = applied.linear, applied.angular
        dt = min(now - (self._last_write if self._last_write is not None else now), 0.1)
        linear = _step_towards(self._sent[0], linear, limits.max_linear_accel * dt)
        angular = _step_towards(self._sent[1], angular, limits.max_angular_accel * dt)
        left, right = self.drive.motor_velocities(linear, angular)
        fastest = max(abs(left), abs(right))
        if fastest > limits.max_motor_velocity:
            scale = limits.max_motor_velocity / fastest
            left, right, linear, angular = (
                left * scale,
                right * scale,
                linear * scale,
                angular * scale,
            )
        self._sent = (linear, angular)
        self._last_write = now
        self._send_velocities(left, right)

    def _send_velocities(self, left: float, right: float) -> None:
        for axis, velocity in ((self.left, left), (self.right, right)):
            self._send(
                self.codec.encode(
                    axis.node_id, Cmd.SET_INPUT_VEL, Input_Vel=velocity, Input_Torque_FF=0.0
                )
            )

    def _send(self, frame: can.Message) -> None:
        try:
            self.bus.send(frame, timeout=SEND_TIMEOUT_S)
        except _BUS_ERRORS as error:
            self.stats.send_errors += 1
            log.warning("CAN send error (%d so far): %s", self.stats.send_errors, error)
            return
        self.stats.frames_out += 1

    def _integrate(self) -> None:
        left, right = self.left, self.right
        if left.fresh_position and right.fresh_position:
            assert left.position is not None and right.position is not None
            self.odometry_integrator.update(left.position, right.position)
            left.fresh_position = right.fresh_position = False

    def _health(self, now: float) -> str | None:
        """Why the axes are not fit to drive right now, or None."""
        safety = self.config.safety
        for axis in (self.left, self.right):
            label = f"{axis.name} axis (node {axis.node_id})"
            heard = axis.last_heartbeat if axis.last_heartbeat is not None else self._armed_at
            if now - heard > safety.heartbeat_timeout:
                return f"{label} silent for {now - heard:.2f} s"
            error = axis.error & ~AXIS_ERROR_ESTOP_REQUESTED if self.estopped else axis.error
            settled = now - self._armed_at > safety.arm_grace
            if error and (settled or not self.armed):
                return f"{label} reports axis error {axis.error:#x}"
            if (
                self.armed
                and settled
                and axis.last_heartbeat is not None
                and axis.last_heartbeat > self._armed_at + safety.arm_grace
                and axis.state != AxisState.CLOSED_LOOP_CONTROL
            ):
                return f"{label} left closed loop (state {axis.state})"
        return None

    def _watchdog(self, now: float) -> None:
        problem = self._health(now)
        if problem is None or self.fault is not None:
            return
        self.fault = problem
        self.latched = True
        self.stats.faults += 1
        log.error("fault: %s; stopping both wheels", problem)
        self._halt()
        self._set_state(AxisState.IDLE)
        self.armed = False
        self._last_recovery = now
        self.on_fault(Fault(source=self.source, message=problem, active=True, stamp=now))

    def _recover(self, now: float) -> None:
        if self._health(now) is None:
            log.info("fault cleared (%s); waiting to be re-armed", self.fault)
            self.on_fault(
                Fault(source=self.source, message=f"cleared: {self.fault}", active=False, stamp=now)
            )
            self.fault = None
            return
        if now - self._last_recovery >= self.config.safety.recovery_interval:
            self._last_recovery = now
            for axis in (self.left, self.right):
                self._send(self.codec.encode(axis.node_id, Cmd.CLEAR_ERRORS))


def _step_towards(current: float, target: float, max_step: float) -> float:
    return current + max(-max_step, min(max_step, target - current))


NAME = "can-base"
"""Node name: liveliness token ``alive/can-base``, fault key ``fault/can-base``."""


class CanBaseDriver:
    """The CAN base as a node component: bus and receive thread per lifecycle, Zenoh I/O.

    A receive thread drains the bus into :class:`CanBase` (which is thread-safe); the node's
    loop thread applies ``cmd_vel`` the moment it arrives (the frame leaves in the same call),
    runs the periodic step and publishes odometry and faults.
    """

    def __init__(self, config: CanBaseConfig, keys: Keys) -> None:
        self.config = config
        self.keys = keys
        self.base: CanBase | None = None
        self._bus: can.BusABC | None = None
        self._node: Node | None = None
        self._rx: threading.Thread | None = None
        self._rx_stop = threading.Event()
        self._next_step = 0.0
        self._next_odometry = 0.0
        self._quiet_since: float | None = None
        self._seen = (0, 0)

    # lifecycle
    def on_configure(self) -> None:
        self._bus = self.config.bus.open()
        self.base = CanBase(self.config, self._bus, on_fault=self._publish_fault, source=NAME)

    def on_activate(self) -> None:
        assert self.base is not None
        now = time.monotonic()
        self.base.start(now)
        self._next_step = self._next_odometry = now
        self._quiet_since = None
        self._rx_stop.clear()
        self._rx = threading.Thread(target=self._receive_loop, name="can-rx", daemon=True)
        self._rx.start()

    def on_deactivate(self) -> None:
        if self.base is not None:
            self.base.stop()
        self._stop_receiving()

    def on_cleanup(self) -> None:
        self._close()

    def on_error(self, error: BaseException) -> bool:
        if self.base is not None:
            self.base.stop()  # best effort: the bus may be what failed
        self._stop_receiving()
        self._close()
        return True

    # node
    def declare(self, node: Node) -> None:
        self._node = node
        node.subscribe(self.keys.cmd_vel, CmdVel)
        node.subscribe(self.keys.estop, EStop)

    def handle(self, event: Event, now: float) -> None:
        if self.base is None or not isinstance(event, Received):
            return
        if isinstance(event.message, CmdVel):
            self.base.command(event.message, now)
        elif isinstance(event.message, EStop):
            self.base.set_estop(event.message, now)

    def cycle(self, node: Node, now: float) -> float:
        assert self.base is not None
        if self._rx is not None and not self._rx.is_alive():
            raise RuntimeError("CAN receive thread ended: reopening the bus")
        if now >= self._next_step:
            self.base.step(now)
            self._next_step = max(self._next_step + 1.0 / self.config.control_rate, now)
            self._check_bus(now)
        if now >= self._next_odometry:
            odometry = self.base.odometry(now)
            if odometry is not None:
                node.publish(self.keys.odom, odometry)
            self._next_odometry = max(self._next_odometry + 1.0 / self.config.odometry_rate, now)
        return min(self._next_step, self._next_odometry) - time.monotonic()

    def status(self) -> str:
        if self.base is None:
            return "no bus"
        stats = self.base.stats
        state = (
            "fault: " + self.base.fault
            if self.base.fault
            else ("armed" if self.base.armed else "disarmed")
        )
        return (
            f"{state}; frames in {stats.frames_in} out {stats.frames_out}; unknown "
            f"{stats.unknown_frames} malformed {stats.malformed_frames} error frames "
            f"{stats.error_frames} bus errors {stats.bus_errors} send errors {stats.send_errors}"
        )

    # internals
    def _receive_loop(self) -> None:
        base = self.base
        assert base is not None
        while not self._rx_stop.is_set():
            errors = base.stats.bus_errors
            base.receive(0.05, time.monotonic)
            if base.stats.bus_errors > errors:
                self._rx_stop.wait(0.05)  # a failing adapter: do not spin

    def _check_bus(self, now: float) -> None:
        """Raise (to reopen the bus) after ``bus_reset_s`` of errors without a frame."""
        assert self.base is not None
        stats = self.base.stats
        seen = (stats.frames_in, stats.bus_errors + stats.send_errors)
        # a cycle without a new error is not a recovery: the receive thread, failing, waits
        # longer than a cycle between attempts; only a received frame is
        if seen[0] != self._seen[0]:
            self._quiet_since = None
        elif seen[1] != self._seen[1]:
            if self._quiet_since is None:
                self._quiet_since = now
            elif now - self._quiet_since > self.config.bus_reset_s:
                raise RuntimeError(f"CAN bus failing for {self.config.bus_reset_s:g} s: reopening")
        self._seen = seen

    def _stop_receiving(self) -> None:
        self._rx_stop.set()
        if self._rx is not None:
            self._rx.join(timeout=2.0)
            self._rx = None

    def _close(self) -> None:
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except _BUS_ERRORS as error:
                log.warning("closing the CAN bus: %s", error)
        self._bus = None
        self.base = None

    def _publish_fault(self, fault: Fault) -> None:
        if self._node is not None:
            self._node.publish(self.keys.fault(NAME), fault)


main = driver_main(NAME, __doc__, CanBaseConfig, CanBaseDriver)
"""``sspql driver can-base [--config FILE] [options]`` (:func:`drivers.runner.driver_main`)."""
