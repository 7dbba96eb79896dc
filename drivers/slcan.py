"""python-can's ``slcan`` bus, whose send fails only when part of the frame was not written.

pyserial's POSIX ``write`` with a ``write_timeout`` looks at the clock after each
``os.write`` and before it looks whether anything is left to write (pyserial issue #281): a
process that is not scheduled for longer than the timeout while it writes (CPU starvation)
gets ``SerialTimeoutException`` for a line that went out whole. python-can's slcan bus makes
the send timeout the port's write timeout and turns that into a ``CanOperationError``, so the
CAN driver counted, and logged, send errors for frames the adapter had received.

:class:`SlcanBus` writes the line itself on a POSIX port: it waits for the port (up to the
send timeout) only while bytes remain, and a timeout says how many were left unsent.
Everything else is python-can's own bus.
"""

from __future__ import annotations

import contextlib
import os
import select
import time

import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus


class SlcanBus(slcanBus):
    """``interface = "slcan"`` as python-can has it, with :func:`write_within` for lines."""

    def _write(self, string: str) -> None:
        port = self.serialPortOrig
        data = string.encode() + self.LINE_TERMINATOR
        fd = getattr(port, "fd", None)
        with error_check("Could not write to serial device"):
            if isinstance(fd, int):
                write_within(fd, data, port.write_timeout)
            else:  # not a POSIX serial port (e.g. a socket:// URL): pyserial's own write
                port.write(data)
            port.flush()


def write_within(fd: int, data: bytes, timeout: float | None) -> None:
    """Write all of ``data`` to the non-blocking descriptor ``fd``, waiting at most
    ``timeout`` s (None: as long as it takes) for room while bytes remain.

    Raises ``serial.SerialTimeoutException`` naming the bytes left unsent when the time is
    up with some left; a complete write never raises, however late it returns.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    rest = memoryview(data)
    while True:
        with contextlib.suppress(BlockingIOError):  # no room at all: wait below
            rest = rest[os.write(fd, rest) :]
        if not rest:
            return
        left = None if deadline is None else deadline - time.monotonic()
        if (left is not None and left <= 0) or not select.select([], [fd], [], left)[1]:
            raise serial.SerialTimeoutException(
                f"write timeout: {len(rest)} of {len(data)} bytes not sent"
            )
