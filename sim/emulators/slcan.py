"""A USB-CAN adapter speaking SLCAN on a pseudo-terminal: CAN across processes on one host.

python-can's ``virtual`` bus reaches only the same process and ``udp_multicast`` leaves the
machine, and there is no SocketCAN here. A serial-line CAN adapter needs neither: the driver
opens python-can's ``slcan`` interface on the pty's slave path exactly as it would open a real
CANable on ``/dev/ttyACM0``, and :class:`SlcanPty` plays the adapter on the master side. It is
itself a python-can bus, so the ODrive emulator runs unchanged on it or on ``virtual``.

The adapter protocol (Lawicel SLCAN, the subset python-can's ``slcan`` uses): ``O``/``L`` open
the channel, ``C`` closes it, ``Sn`` sets the bitrate, ``V``/``N`` ask version and serial
number; each is acknowledged with ``\\r`` (``\\a`` for an unknown command). Frames are
``tIIILDD..`` (11-bit), ``TIIIIIIIILDD..`` (29-bit), ``r``/``R`` for remote frames, each
acknowledged with ``z``/``Z`` like a CANable. Frames go to the driver only while the channel is
open, as on a real adapter.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import tty
from collections import deque
from pathlib import Path

import can

log = logging.getLogger(__name__)

_OK = b"\r"
_ERROR = b"\a"
_MAX_LINE = 64


class SlcanPty(can.BusABC):
    """The adapter end of an SLCAN link; the driver opens :attr:`path` with ``interface="slcan"``.

    ``link`` optionally names a symlink to the pty (a stable path, like udev's
    ``/dev/serial/by-id``). The slave side is kept open here too, so the link survives the
    driver closing and reopening it.
    """

    def __init__(self, link: str | Path | None = None, **kwargs: object) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR->NL translation before the driver opens it
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.link = Path(link) if link is not None else None
        if self.link is not None:
            self.link.unlink(missing_ok=True)
            self.link.symlink_to(self.path)
        self.channel_open = False
        self.bitrate_command = ""
        self.malformed_lines = 0
        self.dropped_frames = 0
        self._buffer = bytearray()
        self._frames: deque[can.Message] = deque()
        super().__init__(channel=self.path, **kwargs)  # type: ignore[arg-type]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._frames:
            readable, _, _ = select.select([self._master], [], [], timeout)
            if readable:
                self._read_available()
        if self._frames:
            return self._frames.popleft(), False
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Pass a frame to the driver (dropped, and counted, while the channel is closed)."""
        if not self.channel_open:
            self.dropped_frames += 1
            return
        if msg.is_extended_id:
            head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
        body = "" if msg.is_remote_frame else msg.data.hex().upper()
        self._write((head + body).encode() + _OK, timeout if timeout is not None else 0.05)

    def shutdown(self) -> None:
        """Close both ends of the pty and remove the symlink."""
        super().shutdown()
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.link is not None:
            self.link.unlink(missing_ok=True)

    def write_raw(self, data: bytes) -> None:
        """Put bytes on the line as they are (tests use it to inject line noise)."""
        self._write(data, 0.05)

    def _read_available(self) -> None:
        try:
            chunk = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError as error:  # EIO: nobody holds the slave (cannot happen while we do)
            log.debug("slcan pty read: %s", error)
            return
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
            self._write(b"z\r" if kind in ("t", "r") else b"Z\r", 0.05)
        elif text in ("O", "L"):
            self.channel_open = True
            self._write(_OK, 0.05)
        elif text == "C":
            self.channel_open = False
            self._write(_OK, 0.05)
        elif kind in ("S", "s", "Y") or text == "":
            self.bitrate_command = text or self.bitrate_command
            self._write(_OK, 0.05)
        elif text == "V":
            self._write(b"V1013\r", 0.05)
        elif text == "N":
            self._write(b"NSSPQ\r", 0.05)
        else:
            self._reject(text)

    def _reject(self, text: str) -> None:
        self.malformed_lines += 1
        log.debug("slcan: bad line %r", text)
        self._write(_ERROR, 0.05)

    def _write(self, data: bytes, timeout: float) -> None:
        """Write all of ``data`` or drop the rest if the driver stops reading for ``timeout``."""
        view = memoryview(data)
        while view:
            try:
                written = os.write(self._master, view)
            except BlockingIOError:
                _, writable, _ = select.select([], [self._master], [], timeout)
                if not writable:
                    self.dropped_frames += 1
                    return
                continue
            except OSError as error:
                if error.errno != errno.EIO:
                    raise
                self.dropped_frames += 1
                return
            view = view[written:]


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
