"""The sonar ring's microcontroller: MAVLink 2 on a pseudo-terminal, from simulated scans.

:class:`SonarRingPty` turns each :class:`~interfaces.messages.SonarScan` of
``sim.sensors.SonarRing`` into what the real ring sends: one DISTANCE_SENSOR per sonar (a
dropout sends nothing for that sonar, so it ages on the driver's side), or one
OBSTACLE_DISTANCE for the ring, or both. The driver opens :attr:`SonarRingPty.link` (a stable
symlink, like ``/dev/serial/by-id/...``) or :attr:`SonarRingPty.path`. Tests add line noise
with :meth:`write_raw` and pull the plug with :meth:`unplug` / :meth:`replug` (a new pty
behind the same symlink, as a USB device re-enumerating). The pty end is
:class:`~sim.emulators.pty.Pty`.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Literal

import msgspec

from drivers.mavlink import mavlink
from interfaces.messages import SonarGeometry, SonarScan
from sim.emulators.pty import Pty

log = logging.getLogger(__name__)

OBSTACLE_BINS = 72
"""OBSTACLE_DISTANCE always carries 72 distances."""


class SonarEmulatorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which messages the emulated ring sends and its MAVLink identity."""

    messages: Literal["distance_sensor", "obstacle_distance", "both"] = "distance_sensor"
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE


class SonarRingPty:
    """A MAVLink 2 sonar ring on a pty; ``link`` is an optional stable symlink to it."""

    def __init__(
        self,
        geometry: SonarGeometry,
        config: SonarEmulatorConfig | None = None,
        *,
        link: str | Path | None = None,
    ) -> None:
        self.geometry = geometry
        self.config = config or SonarEmulatorConfig()
        self.link = Path(link) if link is not None else None
        self._mav = mavlink.MAVLink(
            None, srcSystem=self.config.system_id, srcComponent=self.config.component_id
        )
        self.unplugged_writes = 0
        self._pty: Pty | None = None
        self.path = ""
        self.replug()

    @property
    def dropped_writes(self) -> int:
        """Writes lost: while unplugged, or while the driver was not reading."""
        return self.unplugged_writes + (self._pty.dropped if self._pty is not None else 0)

    def replug(self) -> None:
        """Unplug if plugged, then come back as a new pty under another node name, the
        symlink pointed at it (a USB device re-enumerating as ``/dev/ttyACM1``)."""
        previous = self.path
        self.unplug()
        self._pty = Pty(self.link, avoid=previous)
        self.path = self._pty.path

    def unplug(self) -> None:
        """Close the pty (the driver's reads fail) and remove the symlink."""
        if self._pty is not None:
            self._pty.close()
            self._pty = None

    close = unplug

    def send_scan(self, scan: SonarScan, time_ms: int) -> None:
        """Write one scan as the configured MAVLink messages (``time_ms``: ring uptime)."""
        frames = b""
        if self.config.messages in ("distance_sensor", "both"):
            frames += self._distance_sensors(scan, time_ms)
        if self.config.messages in ("obstacle_distance", "both"):
            frames += self._obstacle_distance(scan, time_ms)
        self.write_raw(frames)

    def write_raw(self, data: bytes) -> None:
        """Put bytes on the line as they are (whole, or not at all if the reader is stuck)."""
        if self._pty is None:
            self.unplugged_writes += 1
            return
        self._pty.write(data)

    def _limits_cm(self) -> tuple[int, int]:
        return round(self.geometry.min_range * 100), round(self.geometry.max_range * 100)

    def _distance_sensors(self, scan: SonarScan, time_ms: int) -> bytes:
        low, high = self._limits_cm()
        out = b""
        for sonar, (angle, reading, ok) in enumerate(
            zip(self.geometry.angles, scan.ranges, scan.valid, strict=True)
        ):
            if not ok:
                continue  # a dropout: this sonar reports nothing this cycle
            message = self._mav.distance_sensor_encode(
                time_boot_ms=time_ms,
                min_distance=low,
                max_distance=high,
                current_distance=_centimetres(reading, high),
                type=mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND,
                id=sonar,
                orientation=_rotation(angle),
                covariance=255,
                horizontal_fov=self.geometry.beam_width,
                vertical_fov=self.geometry.beam_width,
            )
            out += message.pack(self._mav)
        return out

    def _obstacle_distance(self, scan: SonarScan, time_ms: int) -> bytes:
        """The ring as bins of 360/n degrees clockwise from forward (body FRD)."""
        low, high = self._limits_cm()
        count = len(self.geometry.angles)
        increment = 360.0 / count
        distances = [65535] * OBSTACLE_BINS
        for angle, reading, ok in zip(self.geometry.angles, scan.ranges, scan.valid, strict=True):
            index = round((-math.degrees(angle) % 360.0) / increment) % count
            if ok:
                distances[index] = _centimetres(reading, high)
        message = self._mav.obstacle_distance_encode(
            time_usec=time_ms * 1000,
            sensor_type=mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND,
            distances=distances,
            increment=int(increment),
            min_distance=low,
            max_distance=high,
            increment_f=increment,
            angle_offset=0.0,
            frame=mavlink.MAV_FRAME_BODY_FRD,
        )
        return bytes(message.pack(self._mav))


def _centimetres(reading: float, max_cm: int) -> int:
    """A range in cm; a reading at the limit means nothing seen: ``max_distance + 1``."""
    centimetres = round(reading * 100)
    return max_cm + 1 if centimetres >= max_cm else centimetres


def _rotation(angle: float) -> int:
    """MAV_SENSOR_ROTATION yaw step (45 degrees, clockwise) nearest a CCW mounting angle."""
    return round((-math.degrees(angle) % 360.0) / 45.0) % 8
