"""The 16-sonar ring: MAVLink 2 over a serial port in, complete ``SonarScan`` messages out.

The ring's microcontroller reports each sonar as a DISTANCE_SENSOR (``id`` 0-15,
``current_distance`` in cm; a value past ``max_distance`` means nothing in range) or the whole
ring as one OBSTACLE_DISTANCE (``distances`` in cm at ``angle_offset + i * increment`` degrees,
clockwise in the body FRD frame; 65535 unknown, ``max_distance + 1`` nothing seen). Both are
accepted, also mixed.

- :class:`SonarAssembler` keeps each sonar's latest reading and builds scans: every scan has
  all 16 sonars with their age; a sonar silent for ``stale_after`` s is reported invalid (at
  ``max_range``), never its old reading forever.
- :class:`SonarLink` owns the serial port through pymavlink: line noise and bad CRCs arrive as
  pymavlink's BAD_DATA and are counted; a read error (unplugged port) or a silent line closes
  the port and reopens it with exponential back-off, following a ``/dev/serial/by-id/...``
  link afresh each time (:func:`drivers.devices.device_node`: the ring may come back under
  another node). Nothing here raises into the node.
- :class:`SonarRingReader` joins the two for the node loop; the emulator on a pseudo-terminal
  (``sim.emulators.sonar_ring``) feeds the same path the real ring does.

Its configuration is :mod:`drivers.sonar_config`.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.devices import device_node
from drivers.mavlink import mavutil
from drivers.runner import (
    driver_main,
)
from drivers.sonar_config import SonarDriverConfig
from interfaces.keys import Keys
from interfaces.messages import N_SONARS, SonarScan
from runtime.node import DropLog, Event, Node

log = logging.getLogger(__name__)

UNKNOWN_DISTANCE = 65535
"""OBSTACLE_DISTANCE bin value for "no information"."""


@dataclass
class SonarStats:
    """Counters of everything that came over the line, good or bad."""

    messages: int = 0
    readings: int = 0
    bad_data: int = 0
    crc_errors: int = 0
    bad_ids: int = 0
    other_messages: int = 0
    io_errors: int = 0
    reconnects: int = 0
    scans: int = 0


class SonarAssembler:
    """Latest reading per sonar -> complete scans with ages and staleness."""

    def __init__(self, config: SonarDriverConfig, stats: SonarStats | None = None) -> None:
        self.config = config
        self.stats = stats or SonarStats()
        self._ranges = [config.max_range] * N_SONARS
        self._seen: list[float | None] = [None] * N_SONARS
        self._updated = [False] * N_SONARS
        self._last_scan: float | None = None
        self._epoch: float | None = None  # first time anything happened: age of the unheard
        # CCW mounting angles (deg) for mapping OBSTACLE_DISTANCE bins to sonars
        self._angles = [a % 360.0 for a in config.angles_deg]

    def reading(self, sonar: int, distance_cm: int, max_cm: int, now: float) -> None:
        """One sonar's distance in cm (past ``max_cm``: nothing in range) received at ``now``."""
        if not 0 <= sonar < N_SONARS:
            self.stats.bad_ids += 1
            return
        if self._epoch is None:
            self._epoch = now
        cfg = self.config
        metres = cfg.max_range if distance_cm > max_cm else distance_cm / 100.0
        self._ranges[sonar] = min(max(metres, cfg.min_range), cfg.max_range)
        self._seen[sonar] = now
        self._updated[sonar] = True
        self.stats.readings += 1

    def distance_sensor(self, message: Any, now: float) -> None:
        """Apply a DISTANCE_SENSOR message (one sonar, selected by ``id``)."""
        self.reading(message.id, message.current_distance, message.max_distance, now)

    def obstacle_distance(self, message: Any, now: float) -> None:
        """Apply an OBSTACLE_DISTANCE message: each known bin updates the sonar it points at."""
        increment = message.increment_f or float(message.increment)
        if increment <= 0:
            self.stats.bad_data += 1
            return
        # a bin belongs to the sonar whose beam (or, for coarse bins, whose bin) covers it
        tolerance = 0.5 * max(increment, self.config.beam_width_deg)
        best: dict[int, int] = {}
        for index, distance in enumerate(message.distances):
            if distance == UNKNOWN_DISTANCE:
                continue
            ccw = -(message.angle_offset + index * increment) % 360.0
            sonar = self._nearest_sonar(ccw, tolerance)
            if sonar is not None:
                best[sonar] = min(distance, best.get(sonar, distance))
        for sonar, distance in best.items():
            self.reading(sonar, distance, message.max_distance, now)

    def _nearest_sonar(self, ccw: float, tolerance: float) -> int | None:
        gaps = [abs((angle - ccw + 180.0) % 360.0 - 180.0) for angle in self._angles]
        nearest = min(range(N_SONARS), key=gaps.__getitem__)
        return nearest if gaps[nearest] <= tolerance + 1e-6 else None

    def due(self, now: float) -> bool:
        """True when every live sonar reported since the last scan, or the interval ran out."""
        if self._last_scan is None:
            return any(self._updated)
        if now - self._last_scan >= self.config.max_scan_interval:
            return True
        live = [i for i in range(N_SONARS) if self._live(i, now)]
        return bool(live) and all(self._updated[i] for i in live)

    def _live(self, sonar: int, now: float) -> bool:
        seen = self._seen[sonar]
        return seen is not None and now - seen <= self.config.stale_after

    def scan(self, now: float) -> SonarScan:
        """All 16 sonars now: range (m), age (s), valid (heard within ``stale_after``)."""
        if self._epoch is None:
            self._epoch = now
        epoch = self._epoch
        ages = [now - (seen if seen is not None else epoch) for seen in self._seen]
        valid = [self._live(i, now) for i in range(N_SONARS)]
        ranges = [
            r if ok else self.config.max_range for r, ok in zip(self._ranges, valid, strict=True)
        ]
        self._updated = [False] * N_SONARS
        self._last_scan = now
        self.stats.scans += 1
        return SonarScan(
            ranges=ranges, ages=ages, valid=valid, max_range=self.config.max_range, stamp=now
        )


Connect = Callable[[str, int], Any]
"""Opens a MAVLink connection (``mavutil.mavlink_connection`` or a test's stand-in)."""


def _open_serial(port: str, baud: int) -> Any:
    return mavutil.mavlink_connection(port, baud=baud, robust_parsing=True)


class SonarLink:
    """The serial port as a stream of MAVLink messages that survives noise and unplugging."""

    def __init__(
        self,
        config: SonarDriverConfig,
        stats: SonarStats | None = None,
        *,
        connect: Connect = _open_serial,
    ) -> None:
        self.config = config
        self.stats = stats or SonarStats()
        self._connect = connect
        self._drops = DropLog(log)  # rate-limited warnings about bad data
        self._connection: Any = None
        self._backoff = config.reconnect_initial
        self._next_attempt = -math.inf
        self._last_byte = 0.0

    @property
    def connected(self) -> bool:
        """True while the port is open."""
        return self._connection is not None

    def poll(self, timeout: float, now: Callable[[], float]) -> list[Any]:
        """Messages that arrived within ``timeout`` s (BAD_DATA counted, not returned)."""
        if self._connection is None and not self._reconnect(now()):
            time.sleep(timeout)
            return []
        connection = self._connection
        messages: list[Any] = []
        try:
            readable, _, _ = select.select([connection.fd], [], [], timeout)
            if not readable:
                if now() - self._last_byte > self.config.reopen_after_silence:
                    self._drop(f"no data for {self.config.reopen_after_silence:g} s")
                return messages
            self._last_byte = now()
            for _ in range(4096):
                message = connection.recv_msg()
                if message is None:
                    break
                if message.get_type() == "BAD_DATA":
                    self._bad(message)
                else:
                    self.stats.messages += 1
                    messages.append(message)
        except (OSError, ValueError, mavutil.mavlink.MAVError) as error:
            # pyserial's SerialException is an OSError; EIO when the port goes away
            self.stats.io_errors += 1
            self._drop(f"read failed: {error}")
        return messages

    def close(self) -> None:
        """Close the port (the next poll reopens it)."""
        if self._connection is not None:
            try:
                self._connection.close()
            except OSError as error:
                log.debug("closing %s: %s", self.config.port, error)
            self._connection = None

    def _bad(self, message: Any) -> None:
        reason = str(getattr(message, "reason", ""))
        if "CRC" in reason:
            self.stats.crc_errors += 1
            self._drops.record(f"{self.config.port} (bad CRC)", reason)
        else:
            self.stats.bad_data += 1
            self._drops.record(f"{self.config.port} (line noise)", reason)

    def _drop(self, why: str) -> None:
        log.warning("sonar port %s: %s; reconnecting", self.config.port, why)
        self.close()
        self._next_attempt = -math.inf

    def _reconnect(self, now: float) -> bool:
        if now < self._next_attempt:
            return False
        try:
            node = device_node(self.config.port)  # the link's target now, not at start-up
            self._connection = self._connect(node, self.config.baud)
        except (OSError, ValueError) as error:
            self._next_attempt = now + self._backoff
            log.warning(
                "cannot open sonar port %s (%s); retrying in %.1f s",
                self.config.port,
                error,
                self._backoff,
            )
            self._backoff = min(2.0 * self._backoff, self.config.reconnect_max)
            return False
        self.stats.reconnects += 1
        self._backoff = self.config.reconnect_initial
        self._last_byte = now
        log.info("sonar port %s open (%s)", self.config.port, node)
        return True


class SonarRingReader:
    """Serial link plus assembler: call :meth:`poll` in the node loop, publish what it returns."""

    def __init__(self, config: SonarDriverConfig, *, connect: Connect = _open_serial) -> None:
        self.config = config
        self.stats = SonarStats()
        self.link = SonarLink(config, self.stats, connect=connect)
        self.assembler = SonarAssembler(config, self.stats)

    def poll(self, timeout: float, now: Callable[[], float]) -> SonarScan | None:
        """Read what arrived within ``timeout`` s; a scan when one is due, else None."""
        for message in self.link.poll(timeout, now):
            kind = message.get_type()
            if kind == "DISTANCE_SENSOR":
                self.assembler.distance_sensor(message, now())
            elif kind == "OBSTACLE_DISTANCE":
                self.assembler.obstacle_distance(message, now())
            else:
                self.stats.other_messages += 1
        t = now()
        return self.assembler.scan(t) if self.assembler.due(t) else None

    def close(self) -> None:
        """Close the port."""
        self.link.close()


NAME = "sonar"
"""Node name (liveliness token ``alive/sonar``)."""


class SonarDriver:
    """The sonar ring as a node component: scans on ``sonar/ranges``, geometry on query."""

    def __init__(self, config: SonarDriverConfig, keys: Keys) -> None:
        self.config = config
        self.keys = keys
        self.reader: SonarRingReader | None = None

    def on_configure(self) -> None:
        self.reader = SonarRingReader(self.config)  # the port opens (and reopens) in poll

    def on_activate(self) -> None:
        """Nothing to start: the ring streams by itself."""

    def on_deactivate(self) -> None:
        """Nothing to stop."""

    def on_cleanup(self) -> None:
        if self.reader is not None:
            self.reader.close()
        self.reader = None

    def on_error(self, error: BaseException) -> bool:
        self.on_cleanup()
        return True

    def declare(self, node: Node) -> None:
        node.serve_constant(self.keys.sonar_geometry, self.config.geometry())

    def handle(self, event: Event, now: float) -> None:
        """The ring takes no commands."""

    def cycle(self, node: Node, now: float) -> float:
        assert self.reader is not None
        scan = self.reader.poll(0.02, time.monotonic)
        if scan is not None:
            node.publish(self.keys.sonar_ranges, scan)
        return 0.0

    def status(self) -> str:
        if self.reader is None:
            return "no port"
        stats = self.reader.stats
        return (
            f"{'open' if self.reader.link.connected else 'closed'}; scans {stats.scans} "
            f"messages {stats.messages} bad data {stats.bad_data} bad CRC {stats.crc_errors} "
            f"bad ids {stats.bad_ids} io errors {stats.io_errors} reconnects {stats.reconnects}"
        )


main = driver_main(NAME, __doc__, SonarDriverConfig, SonarDriver)
"""``sspql driver sonar [--config FILE] [options]`` (:func:`drivers.runner.driver_main`)."""
