"""A USB-CAN adapter speaking SLCAN on a pseudo-terminal: CAN across processes on one host.

python-can's ``virtual`` bus reaches only the same process and ``udp_multicast`` leaves the
machine, and there is no SocketCAN here. A serial-line CAN adapter needs neither: the driver
opens python-can's ``slcan`` interface on the pty's slave path exactly as it would open a real
CANable on ``/dev/ttyACM0``, and :class:`SlcanPty` plays the adapter on the master side. It is
itself a python-can bus, so the ODrive emulator runs unchanged on it or on ``virtual``. The
pty end is :class:`~sim.emulators.pty.Pty` (raw, non-blocking, never tears a line).

The adapter protocol (Lawicel SLCAN, the subset python-can's ``slcan`` uses): ``O``/``L`` open
the channel, ``C`` closes it, ``Sn`` sets the bitrate, ``V``/``N`` ask version and serial
number; each is acknowledged with ``\\r`` (``\\a`` for an unknown command). Frames are
``tIIILDD..`` (11-bit), ``TIIIIIIIILDD..`` (29-bit), ``r``/``R`` for remote frames, each
acknowledged with ``z``/``Z`` like a CANable. Frames go to the driver only while the channel is
open, as on a real adapter. :meth:`SlcanPty.unplug` / :meth:`SlcanPty.replug` pull the adapter
and bring it back under a new node name behind the same link.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from pathlib import Path

import can

from sim.emulators.pty import Pty

log = logging.getLogger(__name__)

_OK = b"\r"
_ERROR = b"\a"
_MAX_LINE = 64


class SlcanPty(can.BusABC):
    """The adapter end of an SLCAN link; the driver opens :attr:`path` with ``interface="slcan"``.

    ``link`` optionally names a stable symlink to the pty (see :class:`~sim.emulators.pty.Pty`).
    """

    def __init__(self, link: str | Path | None = None, **kwargs: object) -> None:
        self.pty = Pty(link)
        self.path = self.pty.path
        self.link = self.pty.link
        self.plugged = True
        self.channel_open = False
        self.bitrate_command = ""
        self.malformed_lines = 0
        self.closed_drops = 0
        self._lost = 0
        self._buffer = bytearray()
        self._frames: deque[can.Message] = deque()
        super().__init__(channel=self.path, **kwargs)  # type: ignore[arg-type]

    @property
    def dropped_frames(self) -> int:
        """Frames not delivered: the channel was closed, or the driver stopped reading."""
        return self.closed_drops + self._lost + self.pty.dropped

    def unplug(self) -> None:
        """Pull the adapter out: the pty closes (the driver's reads fail), the link goes."""
        if self.plugged:
            self._lost += self.pty.dropped
            self.pty.close()
            self.plugged = self.channel_open = False
            self._buffer.clear()
            self._frames.clear()

    def replug(self) -> None:
        """Unplug if plugged, then come back as a new pty under another node name behind
        the same link (a USB adapter re-enumerating); the channel is closed until the
        driver opens it again, as on a real adapter."""
        self.unplug()
        self.pty = Pty(self.link, avoid=self.path)
        self.path = self.pty.path
        self.plugged = True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.plugged:
            time.sleep(timeout or 0.0)
            return None, False
        if not self._frames:
            self._take(self.pty.read(timeout))
        if self._frames:
            return self._frames.popleft(), False
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Pass a frame to the driver (dropped, and counted, while the channel is closed)."""
        if not self.channel_open:
            self.closed_drops += 1
            return
        if msg.is_extended_id:
            head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
        body = "" if msg.is_remote_frame else msg.data.hex().upper()
        self.pty.write((head + body).encode() + _OK)

    def shutdown(self) -> None:
        """Close the pty and remove the symlink."""
        super().shutdown()
        self.unplug()

    def write_raw(self, data: bytes) -> None:
        """Put bytes on the line as they are (tests use it to inject line noise)."""
        if self.plugged:
            self.pty.write(data)

    def _take(self, chunk: bytes) -> None:
        self._buffer.extend(chunk)
        while True:
            end = self._buffer.find(_OK)
            if end < 0:
                if len(self._buffer) > _MAX_LINE:  # noise without a terminator
                    self.malformed_lines += 1
                    self._buffer.clear()
                return
            line = bytes(self._buffer[:end])
            del self._buffer[: end + 1]
            self._command(line)

    def _command(self, line: bytes) -> None:
        text = line.decode("ascii", errors="replace")
        kind = text[:1]
        if kind in ("t", "T", "r", "R"):
            frame = _parse_frame(text)
            if frame is None:
                self._reject(text)
                return
            self._frames.append(frame)
            self.pty.write(b"z\r" if kind in ("t", "r") else b"Z\r")
        elif text in ("O", "L"):
            self.channel_open = True
            self.pty.write(_OK)
        elif text == "C":
            self.channel_open = False
            self.pty.write(_OK)
        elif kind in ("S", "s", "Y") or text == "":
            self.bitrate_command = text or self.bitrate_command
            self.pty.write(_OK)
        elif text == "V":
            self.pty.write(b"V1013\r")
        elif text == "N":
            self.pty.write(b"NSSPQ\r")
        else:
            self._reject(text)

    def _reject(self, text: str) -> None:
        self.malformed_lines += 1
        log.debug("slcan: bad line %r", text)
        self.pty.write(_ERROR)


def _parse_frame(text: str) -> can.Message | None:
    """An SLCAN frame line as a ``can.Message``, or None if it is malformed."""
    extended = text[0] in "TR"
    remote = text[0] in "rR"
    id_len = 8 if extended else 3
    try:
        arbitration = int(text[1 : 1 + id_len], 16)
        dlc = int(text[1 + id_len])
        data = b"" if remote else bytes.fromhex(text[2 + id_len :])
    except (ValueError, IndexError):
        return None
    too_big = arbitration >= (1 << (29 if extended else 11))
    if dlc > 8 or too_big or (not remote and len(data) != dlc):
        return None
    return can.Message(
        arbitration_id=arbitration,
        is_extended_id=extended,
        is_remote_frame=remote,
        dlc=dlc,
        data=data,
    )
