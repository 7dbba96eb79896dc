"""ODrive "CAN Simple" (firmware 0.5.x) frames, encoded and decoded through the project's DBC.

An 11-bit arbitration id is ``node_id << 5 | cmd_id``; payloads are little-endian. The layout
of every message lives in ``odrive-cansimple.dbc`` beside this module (frame ids for node 0,
shipped inside the package and found through :mod:`importlib.resources`, so an installed
driver never looks into a source tree) and is applied with cantools, so this module holds no
byte offsets of its own. Used by the base driver and by the ODrive emulator alike.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

DEFAULT_DBC: Traversable = files("drivers") / "odrive-cansimple.dbc"
"""The DBC shipped in this package (a deployment's ``dbc`` key replaces it)."""

CMD_BITS = 5
MAX_NODE_ID = (1 << (11 - CMD_BITS)) - 1  # 63


class Cmd(enum.IntEnum):
    """Command ids (low 5 bits of the arbitration id) used here."""

    HEARTBEAT = 0x001
    ESTOP = 0x002
    SET_AXIS_STATE = 0x007
    GET_ENCODER_ESTIMATES = 0x009
    SET_CONTROLLER_MODE = 0x00B
    SET_INPUT_VEL = 0x00D
    CLEAR_ERRORS = 0x018


class AxisState(enum.IntEnum):
    """``Axis.AxisState`` values the driver requests or checks."""

    UNDEFINED = 0
    IDLE = 1
    CLOSED_LOOP_CONTROL = 8


class ControlMode(enum.IntEnum):
    """``Controller.ControlMode``."""

    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


class InputMode(enum.IntEnum):
    """``Controller.InputMode`` (the ones that make sense for velocity control)."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2


AXIS_ERROR_ESTOP_REQUESTED = 0x4000
"""Axis error bit an Estop frame sets (0.5.x ``Axis::ERROR_ESTOP_REQUESTED``)."""


class FrameError(ValueError):
    """A received frame that is not a CAN Simple message we understand (the text says why)."""


class UnknownFrame(FrameError):
    """Not one of our commands at all: an extended id, an error frame, an unknown cmd_id."""


class MalformedFrame(FrameError):
    """One of our commands with a payload that does not decode (too short, garbage)."""


def arbitration_id(node_id: int, cmd: int) -> int:
    """The 11-bit id of command ``cmd`` for axis ``node_id``."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id must be in 0..{MAX_NODE_ID}, got {node_id}")
    if not 0 <= cmd < (1 << CMD_BITS):
        raise ValueError(f"cmd_id must be in 0..31, got {cmd}")
    return node_id << CMD_BITS | cmd


def split_id(arbitration: int) -> tuple[int, int]:
    """``(node_id, cmd_id)`` of an 11-bit arbitration id."""
    return arbitration >> CMD_BITS, arbitration & ((1 << CMD_BITS) - 1)


@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded CAN Simple frame: which axis, which command, its signal values."""

    node_id: int
    cmd: Cmd
    signals: dict[str, float]


class CanSimpleCodec:
    """Encodes commands to ``can.Message`` and decodes frames using the DBC's layout."""

    def __init__(self, dbc: str | Path | Traversable = DEFAULT_DBC) -> None:
        """Load ``dbc`` (a file, or a resource of an installed package); ValueError naming it
        when it cannot be read, is not a DBC, or lacks one of the messages used here."""
        source = Path(dbc) if isinstance(dbc, str) else dbc
        try:
            database = cantools.database.load_string(source.read_text(), database_format="dbc")
        except OSError as error:
            raise ValueError(f"{dbc}: cannot read: {error.strerror}") from None
        except UnicodeDecodeError:
            raise ValueError(f"{dbc}: not a DBC file: not text") from None
        except cantools.database.UnsupportedDatabaseFormatError as error:
            raise ValueError(f"{dbc}: not a DBC file: {str(error).splitlines()[0]}") from None
        if not isinstance(database, Database):
            raise ValueError(f"{dbc}: not a CAN database")
        self._messages: dict[Cmd, DbcMessage] = {}
        for cmd in Cmd:
            try:
                self._messages[cmd] = database.get_message_by_frame_id(int(cmd))
            except KeyError:
                raise ValueError(
                    f"{dbc}: no message with frame id {cmd:#05x} ({cmd.name})"
                ) from None

    def encode(self, node_id: int, cmd: Cmd, **signals: float) -> can.Message:
        """The frame for ``cmd`` to (or from) ``node_id``; signals by their DBC names."""
        message = self._messages[cmd]
        data = message.encode(signals, strict=True) if message.length else b""
        return can.Message(
            arbitration_id=arbitration_id(node_id, cmd), is_extended_id=False, data=data
        )

    def decode(self, frame: can.Message) -> Frame:
        """Decode a received frame, or raise :class:`UnknownFrame` / :class:`MalformedFrame`."""
        if frame.is_error_frame:
            raise UnknownFrame("error frame")
        if frame.is_extended_id:
            raise UnknownFrame(f"extended id {frame.arbitration_id:#010x}")
        node_id, cmd_id = split_id(frame.arbitration_id)
        try:
            cmd = Cmd(cmd_id)
        except ValueError:
            raise UnknownFrame(f"unknown command {cmd_id:#04x} from node {node_id}") from None
        message = self._messages[cmd]
        if frame.is_remote_frame:
            return Frame(node_id, cmd, {})
        if len(frame.data) < message.length:
            raise MalformedFrame(
                f"{message.name} from node {node_id}: {len(frame.data)} bytes, "
                f"needs {message.length}"
            )
        try:
            values = message.decode(bytes(frame.data), decode_choices=False)
        except Exception as error:  # cantools raises several types for bad payloads
            raise MalformedFrame(f"{message.name} from node {node_id}: {error}") from error
        assert isinstance(values, dict)
        signals = {name: float(v) for name, v in values.items()}  # type: ignore[arg-type]
        if not all(math.isfinite(v) for v in signals.values()):  # a NaN position poisons odometry
            raise MalformedFrame(f"{message.name} from node {node_id}: non-finite {signals}")
        return Frame(node_id, cmd, signals)
