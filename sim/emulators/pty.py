"""A pseudo-terminal as the device end of a serial line, for the wire-level emulators.

The driver opens the slave path (or a stable symlink to it, like udev's
``/dev/serial/by-id/...``, which :func:`point_link` makes or takes over from a killed run)
with pyserial as it would a USB adapter; the emulator reads and
writes the master side without ever blocking. Both ends are set raw at once (no echo, no
CR/NL translation) and the slave is held open here too, so the line survives the driver
closing and reopening it. Writes never tear a message: what the driver has not read yet waits
in a backlog, and a new message is dropped whole (and counted) while the backlog is full.
"""

from __future__ import annotations

import contextlib
import os
import select
import tty
from pathlib import Path

BACKLOG_BYTES = 16 * 1024
"""Bytes kept for a slow reader before new messages are dropped."""


class Pty:
    """One pseudo-terminal; :attr:`path` is the slave's path, :attr:`link` its symlink.

    ``avoid``: a node name the pty must not get (the kernel hands out the lowest free
    number, so a pty closed a moment ago comes back under its old name; a device that
    re-enumerates under another one is what the drivers must survive).
    """

    def __init__(self, link: str | Path | None = None, *, avoid: str = "") -> None:
        self.link = Path(link) if link is not None else None
        self.dropped = 0
        self._master, self._slave = os.openpty()
        if os.ttyname(self._slave) == avoid:
            held = (self._master, self._slave)
            self._master, self._slave = os.openpty()  # the held one keeps the old name taken
            for fd in held:
                os.close(fd)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._backlog = bytearray()
        if self.link is not None:
            point_link(self.link, self.path)

    def fileno(self) -> int:
        """The master side's descriptor (for ``select``)."""
        return self._master

    def read(self, timeout: float | None) -> bytes:
        """What the driver wrote, waiting up to ``timeout`` s (b"" if nothing)."""
        self.flush()
        readable, _, _ = select.select([self._master], [], [], timeout)
        if not readable:
            return b""
        try:
            return os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def write(self, message: bytes) -> bool:
        """Queue one whole message for the driver; False (and counted) if it was dropped."""
        if len(self._backlog) + len(message) > BACKLOG_BYTES:
            self.dropped += 1
            self.flush()
            return False
        self._backlog += message
        self.flush()
        return True

    def flush(self) -> None:
        """Hand the backlog to the kernel as far as the driver's side takes it."""
        while self._backlog:
            try:
                written = os.write(self._master, self._backlog)
            except (BlockingIOError, OSError):
                return
            del self._backlog[:written]

    def close(self) -> None:
        """Close both sides (the driver's reads fail from now on) and remove the symlink if
        it still points here (a newer pty may have taken it over)."""
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.link is not None:
            with contextlib.suppress(OSError):
                if os.readlink(self.link) == self.path:
                    self.link.unlink()


def point_link(link: Path, target: str) -> None:
    """Make ``link`` a symlink to ``target`` in one step (a reader never finds it missing),
    replacing a link left by an earlier run, live or stale, as udev would.

    Raises FileExistsError if ``link`` exists and is not a symlink: a real file or device
    there is not the emulator's to replace.
    """
    if link.exists() and not link.is_symlink():
        raise FileExistsError(f"{link} exists and is not a symlink: not replacing it")
    link.parent.mkdir(parents=True, exist_ok=True)
    temporary = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    temporary.unlink(missing_ok=True)
    temporary.symlink_to(target)
    os.replace(temporary, link)
