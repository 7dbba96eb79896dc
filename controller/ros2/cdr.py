"""CDR (little endian, ROS 2's default) serialisation of the messages a run is written with.

Why not the serialiser of ``mcap-ros2-support``: it walks the ``.msg`` definition for every
message, field by field (about 390 us per ``nav_msgs/Odometry`` here), so a run of a few
thousand ticks with its 20 messages each would take minutes. Here each message is written by
a few ``struct`` packs in its definition's field order (a few us); the tests check every type
byte for byte against rosbags' serialiser, which knows the ROS 2 definitions itself.

CDR rules used: a 4-byte encapsulation header (``00 01 00 00``: CDR, little endian); each
primitive aligned to its size, counted from the end of that header; a string is its byte
length + 1 (uint32), its UTF-8 bytes and a NUL; a sequence its length (uint32) then its
elements; a fixed array its elements only.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

ENCAPSULATION = b"\x00\x01\x00\x00"
"""CDR, little endian, no options."""

_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_I64 = struct.Struct("<q")
_TIME = struct.Struct("<iI")
_NS_PER_S = 1_000_000_000


def nanoseconds(seconds: float) -> int:
    """Seconds as integer nanoseconds, rounded (0.3 s is 300000000 ns, not 299999999)."""
    return round(seconds * 1e9)


class CdrWriter:
    """Builds one message; :attr:`data` is the serialised message once every field is in."""

    __slots__ = ("data",)

    def __init__(self) -> None:
        self.data = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        """Pad with zeros so the next field starts at a multiple of ``size``."""
        pad = -(len(self.data) - len(ENCAPSULATION)) % size
        if pad:
            self.data += bytes(pad)

    def pack(self, layout: struct.Struct, *values: float | int, align: int) -> None:
        """Fields of one alignment packed together (``layout`` is little endian, unpadded)."""
        self.align(align)
        self.data += layout.pack(*values)

    def uint8(self, value: int) -> None:
        self.data.append(value)

    def boolean(self, value: bool) -> None:
        self.data.append(1 if value else 0)

    def int32(self, value: int) -> None:
        self.pack(_I32, value, align=4)

    def uint32(self, value: int) -> None:
        self.pack(_U32, value, align=4)

    def int64(self, value: int) -> None:
        self.pack(_I64, value, align=8)

    def string(self, text: str) -> None:
        encoded = text.encode()
        self.uint32(len(encoded) + 1)
        self.data += encoded
        self.data.append(0)

    def strings(self, texts: Sequence[str]) -> None:
        """A ``string[]``."""
        self.uint32(len(texts))
        for text in texts:
            self.string(text)

    def float64s(self, values: Sequence[float] | np.ndarray) -> None:
        """A fixed ``float64[N]`` (or the fields of a struct of float64s)."""
        self.align(8)
        self.data += np.asarray(values, dtype="<f8").tobytes()

    def float64_sequence(self, values: Sequence[float] | np.ndarray) -> None:
        """A ``float64[]``."""
        self.uint32(len(values))
        if len(values):
            self.float64s(values)

    def int32_sequence(self, values: Sequence[int] | np.ndarray) -> None:
        """An ``int32[]``."""
        self.uint32(len(values))
        self.data += np.asarray(values, dtype="<i4").tobytes()

    def time(self, ns: int) -> None:
        """A ``builtin_interfaces/Time`` of ``ns`` nanoseconds."""
        self.pack(_TIME, ns // _NS_PER_S, ns % _NS_PER_S, align=4)

    def header(self, ns: int, frame_id: str) -> None:
        """A ``std_msgs/Header``."""
        self.time(ns)
        self.string(frame_id)

    def finish(self) -> bytes:
        """The serialised message."""
        return bytes(self.data)
