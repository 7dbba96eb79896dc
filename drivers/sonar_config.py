"""The sonar driver's configuration: port, ring geometry and timing.

Apart from :mod:`drivers.sonar` so that a process reading a deployment file (every node
through :mod:`sspql.config`) does not load pymavlink for it.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec

from drivers.runner import Device, resolve_path
from interfaces.messages import N_SONARS, SonarGeometry
from runtime.validation import check_positive


def _default_angles() -> list[float]:
    return [360.0 * i / N_SONARS for i in range(N_SONARS)]


class SonarDriverConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Port, ring geometry (degrees CCW from forward, metres) and timing (s) of the sonar driver.

    ``max_scan_interval`` bounds the time between scans when some sonars are silent;
    ``reopen_after_silence`` reopens a port that delivered no byte for that long.
    """

    port: str = "/dev/ttyACM0"
    baud: int = 115200
    angles_deg: list[float] = msgspec.field(default_factory=_default_angles)
    beam_width_deg: float = 15.0
    min_range: float = 0.1
    max_range: float = 5.0
    stale_after: float = 0.5
    max_scan_interval: float = 0.25
    reconnect_initial: float = 0.1
    reconnect_max: float = 2.0
    reopen_after_silence: float = 3.0

    def __post_init__(self) -> None:
        if len(self.angles_deg) != N_SONARS:
            raise ValueError(f"SonarDriverConfig.angles_deg needs {N_SONARS} angles")
        if not 0 <= self.min_range < self.max_range:
            raise ValueError("SonarDriverConfig needs 0 <= min_range < max_range")
        for name in (
            "baud",
            "stale_after",
            "max_scan_interval",
            "reconnect_initial",
            "reconnect_max",
            "reopen_after_silence",
        ):
            check_positive(f"SonarDriverConfig.{name}", getattr(self, name))

    def hardware(self) -> Device:
        """The serial port the ring is on."""
        return Device(f"sonar serial port {self.port}", self.port)

    def resolved(self, base: Path) -> SonarDriverConfig:
        """This config with ``port`` relative to ``base``, the deployment file's folder."""
        return msgspec.structs.replace(self, port=resolve_path(self.port, base))

    def geometry(self) -> SonarGeometry:
        """The ring as the :class:`SonarGeometry` message (radians)."""
        return SonarGeometry(
            angles=[math.radians(a) for a in self.angles_deg],
            beam_width=math.radians(self.beam_width_deg),
            min_range=self.min_range,
            max_range=self.max_range,
        )
