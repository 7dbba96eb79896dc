"""``sspql driver <name>``: a hardware driver node (Player's driver model, a registry)."""

from __future__ import annotations

from runtime.commands import CommandTable, dispatch

DRIVERS: CommandTable = {
    "can-base": ("drivers.can_base:main", "two ODrive wheel controllers on a CAN bus"),
    "sonar": ("drivers.sonar:main", "16-sonar ring over MAVLink 2 on a serial port"),
    "camera": ("drivers.camera:main", "colour camera with HSV blob segmentation"),
}


def main(argv: list[str]) -> int:
    """Run one driver node by name."""
    return dispatch("sspql driver", DRIVERS, argv)
