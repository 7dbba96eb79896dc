"""Sonar ring driver: MAVLink 2 bytes over a real pseudo-terminal, good and bad.

The emulated ring (``sim.emulators.sonar_ring``) writes what the microcontroller would; the
driver reads it through pymavlink and pyserial exactly as on the robot. Noise, bad CRCs,
partial frames and unplugging are injected on the same line.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from drivers.mavlink import mavlink
from drivers.sonar import SonarAssembler, SonarRingReader
from drivers.sonar_config import SonarDriverConfig
from interfaces.messages import N_SONARS, SonarScan
from sim.emulators.sonar_ring import SonarEmulatorConfig, SonarRingPty

RANGES = [0.3 + 0.2 * i for i in range(N_SONARS)]


def ring_scan(valid: list[bool] | None = None) -> SonarScan:
    return SonarScan(
        ranges=list(RANGES),
        ages=[0.0] * N_SONARS,
        valid=valid if valid is not None else [True] * N_SONARS,
        max_range=5.0,
        stamp=0.0,
    )


# -- assembly, on a synthetic clock --------------------------------------------------------


def test_scans_carry_all_sonars_ages_and_go_stale() -> None:
    config = SonarDriverConfig(stale_after=0.5)
    assembler = SonarAssembler(config)
    for sonar in range(N_SONARS):
        assembler.reading(sonar, round(RANGES[sonar] * 100), 500, now=1.0 + 0.001 * sonar)
    assert assembler.due(1.02)
    scan = assembler.scan(1.02)
    assert scan.ranges == pytest.approx(RANGES)
    assert all(scan.valid) and scan.ages[0] == pytest.approx(0.02)
    # sonar 5 falls silent; the others keep reporting
    for t in np.arange(1.1, 1.8, 0.1):
        for sonar in range(N_SONARS):
            if sonar != 5:
                assembler.reading(sonar, 100, 500, now=float(t))
    scan = assembler.scan(1.75)
    assert not scan.valid[5] and scan.ranges[5] == config.max_range  # not its old reading
    assert scan.ages[5] == pytest.approx(1.75 - 1.005)
    assert sum(scan.valid) == N_SONARS - 1


def test_nothing_in_range_bad_ids_and_the_interval() -> None:
    assembler = SonarAssembler(SonarDriverConfig(max_scan_interval=0.25))
    assembler.reading(0, 501, 500, now=0.0)  # past max_distance: nothing seen
    assembler.reading(16, 100, 500, now=0.0)
    assert assembler.stats.bad_ids == 1
    scan = assembler.scan(0.0)
    assert scan.ranges[0] == 5.0 and scan.valid[0]
    assembler.reading(0, 100, 500, now=0.1)
    assert assembler.due(0.1)  # every live sonar (only 0) has reported again
    assembler.scan(0.1)
    assert not assembler.due(0.2) and assembler.due(0.36)  # silent ring: still a scan


def test_obstacle_distance_bins_map_to_sonars() -> None:
    """Bins are clockwise from forward (FRD); sonar 4 looks left (90 degrees CCW)."""
    assembler = SonarAssembler(SonarDriverConfig())
    distances = [65535] * 72
    distances[54] = 120  # 270 deg clockwise at 5 deg per bin = 90 deg CCW: sonar 4
    distances[0] = 80  # straight ahead: sonar 0
    distances[1] = 75  # 5 deg right: still sonar 0, the nearer echo wins
    distances[2] = 200  # 10 deg right: between sonars, more than half a bin from sonar 15
    message = SimpleNamespace(
        distances=distances, increment=5, increment_f=0.0, angle_offset=0.0, max_distance=500
    )
    assembler.obstacle_distance(message, now=0.0)
    scan = assembler.scan(0.0)
    assert scan.ranges[4] == pytest.approx(1.2) and scan.ranges[0] == pytest.approx(0.75)
    assert [i for i, ok in enumerate(scan.valid) if ok] == [0, 4]


# -- over a pseudo-terminal ----------------------------------------------------------------


@pytest.fixture
def ring(tmp_path: Path) -> Iterator[SonarRingPty]:
    emulator = SonarRingPty(
        SonarDriverConfig().geometry(),
        SonarEmulatorConfig(messages="distance_sensor"),
        link=tmp_path / "ttySONAR",
    )
    try:
        yield emulator
    finally:
        emulator.close()


@pytest.fixture
def reader(ring: SonarRingPty) -> Iterator[SonarRingReader]:
    assert ring.link is not None
    reader = SonarRingReader(
        SonarDriverConfig(port=str(ring.link), reconnect_initial=0.02, reconnect_max=0.1)
    )
    try:
        yield reader
    finally:
        reader.close()


def pump(
    reader: SonarRingReader,
    until: Callable[[SonarScan], bool],
    feed: Callable[[], None] = lambda: None,
    timeout: float = 3.0,
) -> SonarScan:
    """Feed and poll until a scan satisfies ``until``; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        feed()
        scan = reader.poll(0.02, time.monotonic)
        if scan is not None and until(scan):
            return scan
    raise AssertionError(f"no matching scan within {timeout} s; stats {reader.stats}")


def test_distance_sensor_stream_gives_complete_scans(
    ring: SonarRingPty, reader: SonarRingReader
) -> None:
    scan = pump(reader, lambda s: all(s.valid), lambda: ring.send_scan(ring_scan(), 0))
    assert scan.ranges == pytest.approx(RANGES)
    assert max(scan.ages) < 0.1
    assert reader.stats.bad_data == reader.stats.crc_errors == 0


def test_obstacle_distance_stream(tmp_path: Path) -> None:
    emulator = SonarRingPty(
        SonarDriverConfig().geometry(), SonarEmulatorConfig(messages="obstacle_distance")
    )
    reader = SonarRingReader(SonarDriverConfig(port=emulator.path))
    try:
        scan = pump(reader, lambda s: all(s.valid), lambda: emulator.send_scan(ring_scan(), 0))
        assert scan.ranges == pytest.approx(RANGES)
    finally:
        reader.close()
        emulator.close()


def test_dropped_sonar_goes_stale_not_repeated(ring: SonarRingPty, reader: SonarRingReader) -> None:
    pump(reader, lambda s: all(s.valid), lambda: ring.send_scan(ring_scan(), 0))
    quiet = [i != 7 for i in range(N_SONARS)]
    scan = pump(reader, lambda s: not s.valid[7], lambda: ring.send_scan(ring_scan(quiet), 0))
    assert scan.ranges[7] == 5.0 and scan.ages[7] > reader.config.stale_after
    assert sum(scan.valid) == N_SONARS - 1


def test_noise_bad_crc_and_partial_frames_are_counted(
    ring: SonarRingPty, reader: SonarRingReader
) -> None:
    rng = np.random.default_rng(5)
    pump(reader, lambda s: all(s.valid), lambda: ring.send_scan(ring_scan(), 0))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=196)
    good = bytearray(mav.distance_sensor_encode(0, 10, 500, 42, 1, 3, 0, 255).pack(mav))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    noise = rng.integers(0, 256, 300, dtype=np.uint8).tobytes().replace(b"\xfd", b"\x00")
    ring.write_raw(noise + bytes(bad_crc) + bytes(good[:20]) + bytes(good))
    # the ring carries on; sonar 3 still reports its real range afterwards
    scan = pump(
        reader,
        lambda s: reader.stats.crc_errors > 0 and all(s.valid),
        lambda: ring.send_scan(ring_scan(), 0),
    )
    assert reader.stats.bad_data >= 1 and reader.stats.crc_errors >= 1
    assert scan.ranges[3] == pytest.approx(RANGES[3])
    assert reader.stats.io_errors == 0


def test_unplug_and_replug_reconnects(ring: SonarRingPty, reader: SonarRingReader) -> None:
    pump(reader, lambda s: all(s.valid), lambda: ring.send_scan(ring_scan(), 0))
    ring.unplug()
    scan = pump(reader, lambda s: not any(s.valid))  # all stale while unplugged
    assert reader.stats.io_errors >= 1 and not reader.link.connected
    time.sleep(0.2)  # several back-off attempts against a missing port
    reader.poll(0.0, time.monotonic)
    ring.replug()
    scan = pump(reader, lambda s: all(s.valid), lambda: ring.send_scan(ring_scan(), 0))
    assert scan.ranges == pytest.approx(RANGES)
    assert reader.stats.reconnects == 2


def test_missing_port_backs_off_without_raising(tmp_path: Path) -> None:
    reader = SonarRingReader(
        SonarDriverConfig(port=str(tmp_path / "nothing"), reconnect_initial=0.01)
    )
    try:
        for _ in range(5):
            assert reader.poll(0.01, time.monotonic) is None
        assert reader.stats.reconnects == 0 and not reader.link.connected
    finally:
        reader.close()


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="16 angles"):
        SonarDriverConfig(angles_deg=[0.0])
    with pytest.raises(ValueError, match="stale_after"):
        SonarDriverConfig(stale_after=0.0)
