"""A pair of ODrive axes at wire level: CAN Simple frames in and out, first-order motors.

Each :class:`OdriveAxis` answers the commands the base driver uses (Set_Axis_State,
Set_Controller_Mode, Set_Input_Vel, Clear_Errors, Estop), follows its velocity setpoint with a
first-order response (time constant ``tau``) while in closed loop, coasts down when idle, and
sends ``Get_Encoder_Estimates`` every 10 ms and ``Heartbeat`` every 100 ms (the firmware
defaults). Tests inject axis errors or silence an axis. The emulator works on any python-can
bus: ``virtual`` in a test, the SLCAN pseudo-terminal of :mod:`sim.emulators.slcan` in the HIL
run. Frames are encoded with the same DBC as the driver (:mod:`drivers.odrive`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import can
import msgspec

from drivers.odrive import (
    AXIS_ERROR_ESTOP_REQUESTED,
    AxisState,
    CanSimpleCodec,
    Cmd,
    ControlMode,
    FrameError,
)

log = logging.getLogger(__name__)

AXIS_ERROR_INVALID_STATE = 0x1
"""Set when closed loop is requested while the axis has an error (0.5.x behaviour)."""


class OdriveEmulatorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Timing of the emulated firmware (s) and the motor's velocity time constant (s)."""

    heartbeat_period: float = 0.1
    encoder_period: float = 0.01
    tau: float = 0.05
    idle_tau: float = 0.15


@dataclass
class OdriveAxis:
    """One emulated axis: state machine, setpoint, motor velocity (turns/s), position (turns)."""

    node_id: int
    tau: float
    idle_tau: float
    state: AxisState = AxisState.IDLE
    error: int = 0
    control_mode: int = int(ControlMode.VELOCITY)
    input_mode: int = 1
    input_vel: float = 0.0
    velocity: float = 0.0
    position: float = 0.0
    silent: bool = False

    def apply(self, cmd: Cmd, signals: dict[str, float]) -> None:
        """Act on one command frame the way the 0.5.x firmware does."""
        if cmd is Cmd.SET_AXIS_STATE:
            requested = int(signals["Axis_Requested_State"])
            if requested == AxisState.CLOSED_LOOP_CONTROL and self.error:
                self.error |= AXIS_ERROR_INVALID_STATE
                self.state = AxisState.IDLE
            elif requested in (AxisState.IDLE, AxisState.CLOSED_LOOP_CONTROL):
                self.state = AxisState(requested)
        elif cmd is Cmd.SET_INPUT_VEL:
            self.input_vel = signals["Input_Vel"]
        elif cmd is Cmd.SET_CONTROLLER_MODE:
            self.control_mode = int(signals["Control_Mode"])
            self.input_mode = int(signals["Input_Mode"])
        elif cmd is Cmd.CLEAR_ERRORS:
            self.error = 0
        elif cmd is Cmd.ESTOP:
            self.fail(AXIS_ERROR_ESTOP_REQUESTED)

    def fail(self, error: int) -> None:
        """Raise an axis error: the axis disarms (idle) like the firmware does."""
        self.error |= error
        self.state = AxisState.IDLE

    def advance(self, dt: float) -> None:
        """Integrate the motor over ``dt`` s."""
        driving = (
            self.state == AxisState.CLOSED_LOOP_CONTROL
            and self.control_mode == ControlMode.VELOCITY
        )
        target, tau = (self.input_vel, self.tau) if driving else (0.0, self.idle_tau)
        previous = self.velocity
        self.velocity = target + (previous - target) * math.exp(-dt / tau)
        self.position += 0.5 * (previous + self.velocity) * dt


class OdrivePair:
    """Two axes sharing one bus, as two single-axis ODrives (or one dual-axis board) would."""

    def __init__(
        self,
        bus: can.BusABC,
        node_ids: tuple[int, int],
        config: OdriveEmulatorConfig | None = None,
        *,
        codec: CanSimpleCodec | None = None,
    ) -> None:
        self.bus = bus
        self.config = config or OdriveEmulatorConfig()
        self.codec = codec or CanSimpleCodec()
        self.axes = {
            node: OdriveAxis(node, self.config.tau, self.config.idle_tau) for node in node_ids
        }
        self.ignored_frames = 0
        self.send_failures = 0
        self._time: float | None = None
        self._next_heartbeat = 0.0
        self._next_encoder = 0.0

    def axis(self, node_id: int) -> OdriveAxis:
        """The emulated axis with CAN node id ``node_id``."""
        return self.axes[node_id]

    def handle(self, frame: can.Message) -> None:
        """Apply one frame from the bus (frames for other nodes or unknown ones are ignored)."""
        try:
            decoded = self.codec.decode(frame)
        except FrameError:
            self.ignored_frames += 1
            return
        axis = self.axes.get(decoded.node_id)
        if axis is None or frame.is_remote_frame:
            self.ignored_frames += 1
            return
        axis.apply(decoded.cmd, decoded.signals)

    def drain(self) -> int:
        """Handle every frame already waiting on the bus; returns how many."""
        count = 0
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            self.handle(frame)
            count += 1
        return count

    def advance(self, now: float) -> None:
        """Move the motors to time ``now`` (s) and send the periodic frames that are due."""
        if self._time is None:
            self._time = self._next_heartbeat = self._next_encoder = now
        dt = now - self._time
        if dt > 0:
            for axis in self.axes.values():
                axis.advance(dt)
            self._time = now
        if now >= self._next_encoder:
            self._next_encoder = _next_tick(self._next_encoder, self.config.encoder_period, now)
            for axis in self.axes.values():
                self._emit(
                    axis,
                    Cmd.GET_ENCODER_ESTIMATES,
                    Pos_Estimate=axis.position,
                    Vel_Estimate=axis.velocity,
                )
        if now >= self._next_heartbeat:
            self._next_heartbeat = _next_tick(
                self._next_heartbeat, self.config.heartbeat_period, now
            )
            for axis in self.axes.values():
                self._emit(
                    axis,
                    Cmd.HEARTBEAT,
                    Axis_Error=axis.error,
                    Axis_State=int(axis.state),
                    Motor_Error_Flag=0,
                    Encoder_Error_Flag=0,
                    Controller_Error_Flag=0,
                    Trajectory_Done_Flag=0,
                )

    def _emit(self, axis: OdriveAxis, cmd: Cmd, **signals: float) -> None:
        if axis.silent:
            return
        try:
            self.bus.send(self.codec.encode(axis.node_id, cmd, **signals))
        except (can.CanError, OSError) as error:
            self.send_failures += 1
            log.debug("emulated ODrive could not send: %s", error)


def _next_tick(scheduled: float, period: float, now: float) -> float:
    """The next multiple of ``period`` after ``now`` on the grid started at ``scheduled``."""
    missed = math.floor((now - scheduled) / period) + 1
    return scheduled + missed * period
