"""Device paths as udev names them: follow a stable link to today's node at every open.

A USB serial adapter, an SLCAN dongle or a camera is best configured by its stable name
(``/dev/serial/by-id/usb-...``, ``/dev/v4l/by-id/...``): a symlink udev points at whatever
node the device got this time (``/dev/ttyACM0``, after a replug perhaps ``/dev/ttyACM1``).
So a driver keeps the configured path as written and asks :func:`device_node` for the node
each time it (re)opens the device, never once at start-up: resolved once, it would keep
trying the old node after a replug, or open whatever device now has that number.

Opening the node rather than the link also keeps the path free of the ``:`` of udev's
``by-path`` names, which pymavlink would take for a UDP address.
"""

from __future__ import annotations

import errno
import logging
import os

log = logging.getLogger(__name__)


def device_node(path: str) -> str:
    """The node ``path`` names right now: a symlink (or chain of them) followed to its
    target as it is at this moment; any other path as it is.

    Raises FileNotFoundError, naming both, when the link points at nothing (the device is
    unplugged and udev has not removed the link yet, or a killed emulator left it).
    """
    if not os.path.islink(path):
        return path
    node = os.path.realpath(path)
    if not os.path.exists(node):
        raise FileNotFoundError(
            errno.ENOENT, f"{path} points to {node}, which does not exist (device unplugged?)"
        )
    log.debug("%s is %s", path, node)
    return node
