"""``sspql emulator <name>``: wire-level emulators of the robot's hardware for HIL runs."""

from __future__ import annotations

from runtime.commands import CommandTable, dispatch

EMULATORS: CommandTable = {
    "hil-world": ("sim.emulators.hil:main", "the world with ODrive, sonar and camera emulators"),
}


def main(argv: list[str]) -> int:
    """Run one emulator by name."""
    return dispatch("sspql emulator", EMULATORS, argv)
