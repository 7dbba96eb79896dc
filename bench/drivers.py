"""``sspql bench drivers``: command-to-wire latency, sonar scan rate and age, camera time.

- **CAN**: a ``cmd_vel`` published on Zenoh to the CAN base driver node, until its
  ``Set_Input_Vel`` frame is on the bus, over python-can's ``virtual`` bus and over the SLCAN
  pseudo-terminal of the HIL run (the ODrive emulator answers on the same bus, so the driver is
  armed and its watchdog content). Commands alternate between two speeds one acceleration
  step apart, so the first frame carrying the new speed is the command's, not a periodic
  rewrite. Also the driver's own share: ``CanBase.command`` to the frame on the bus.
- **Sonar**: the emulated ring writes a 16-sonar DISTANCE_SENSOR cycle every 100 ms into a
  pty; the driver's reader publishes scans. Scan rate, and the age of a cycle from its first
  byte written to the scan that carries it.
- **Camera**: segmentation time per 640x480 frame of rendered scenes, and the whole pipeline
  through the frame file (write, read, segment).

Results go to ``DIR/drivers.json`` and are printed as a table.
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import numpy as np
import zenoh

from bench.stats import summary
from drivers.camera import BlobSegmenter, CameraPipeline
from drivers.can_base import CanBase, CanBaseConfig, CanBaseDriver, CanBusConfig
from drivers.frames import FrameFileSource, FrameFileWriter
from drivers.odrive import Cmd, split_id
from drivers.runner import run_driver
from drivers.sonar import SonarRingReader
from drivers.sonar_config import SonarDriverConfig
from interfaces.codec import encode
from interfaces.keys import Keys
from interfaces.messages import N_SONARS, CmdVel, SonarScan
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.options import refuse, writable_dir
from sim.emulators.odrive import OdrivePair
from sim.emulators.slcan import SlcanPty
from sim.emulators.sonar_ring import SonarRingPty
from sim.render import FrameRenderer
from sim.world import Pose, World

PAUSE_S = 0.05
"""Between two commands: longer than the control period, shorter than the deadman."""


def ms_summary(samples: list[float]) -> dict[str, float]:
    """n, p50, p90, p99, mean and max of durations ``samples`` (s), in milliseconds."""
    return summary(np.asarray(samples) * 1e3, unit="ms")


# -- CAN -----------------------------------------------------------------------------------


class WireTap:
    """Records when the left wheel's ``Set_Input_Vel`` changes value on the bus."""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.changes: list[float] = []
        self._last: float | None = None
        self._lock = threading.Lock()

    def see(self, frame: can.Message) -> None:
        node, cmd = split_id(frame.arbitration_id)
        if node != self.node_id or cmd != Cmd.SET_INPUT_VEL or frame.is_extended_id:
            return
        value = float(np.frombuffer(bytes(frame.data[:4]), dtype="<f4")[0])
        if value != self._last:
            with self._lock:
                self.changes.append(time.perf_counter())
            self._last = value

    def first_after(self, start: float, timeout: float) -> float | None:
        """Seconds from ``start`` to the first change after it (None within ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                later = [stamp for stamp in self.changes[-4:] if stamp >= start]
            if later:
                return later[0] - start
            time.sleep(0.0002)
        return None


@contextmanager
def emulated_bus(transport: str) -> Iterator[tuple[CanBusConfig, WireTap]]:
    """A bus for the driver plus, on the far side, the ODrive emulator and a wire tap."""
    tap = WireTap(0)
    stop = threading.Event()
    if transport == "virtual":
        channel = f"bench-{uuid.uuid4().hex}"
        far: can.BusABC = can.Bus(interface="virtual", channel=channel)
        config = CanBusConfig(interface="virtual", channel=channel)
    else:
        far = SlcanPty()
        config = CanBusConfig(interface="slcan", channel=far.path, options={"sleep_after_open": 0})
    odrive = OdrivePair(far, (0, 1))

    def serve() -> None:
        while not stop.is_set():
            frame = far.recv(timeout=0.0005)
            while frame is not None:
                tap.see(frame)
                odrive.handle(frame)
                frame = far.recv(timeout=0.0)
            odrive.advance(time.monotonic())

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield config, tap
    finally:
        stop.set()
        thread.join(timeout=5)
        far.shutdown()


def can_latency(transport: str, samples: int) -> dict[str, dict[str, float]]:
    """cmd_vel publish -> frame on the wire through the driver node, and the driver alone."""
    results: dict[str, dict[str, float]] = {}
    port = _free_port()
    # Two speeds, a pause longer than the control period between commands: the ramp towards
    # one is complete before the next command, so the first change after a publish is its.
    speeds = (0.100, 0.110)
    with emulated_bus(transport) as (bus_config, tap):
        config = CanBaseConfig(bus=bus_config)
        keys = Keys("bench")
        stop = threading.Event()
        node = threading.Thread(
            target=run_driver,
            args=(
                CanBaseDriver(config, keys),
                ZenohConfig(connect=[loopback(port)]),
                keys,
                "can-base",
            ),
            kwargs={"stop": stop},
            daemon=True,
        )
        with open_session(ZenohConfig(listen=[loopback(port)])) as session:
            publisher = session.declare_publisher(keys.cmd_vel, express=True)
            node.start()
            try:
                # warm up: wait until the route exists and the base is armed and following
                warm = _wait(lambda: _publish_until(publisher, tap, speeds[0]), 10.0)
                if not warm:
                    raise RuntimeError(f"CAN driver over {transport} never answered")
                delays = []
                for index in range(samples):
                    which = (index + 1) % 2
                    payload = encode(CmdVel(speeds[which], 0.0))
                    start = time.perf_counter()
                    publisher.put(payload)
                    delay = tap.first_after(start, 1.0)
                    if delay is not None:
                        delays.append(delay)
                    time.sleep(PAUSE_S)
                results["zenoh_to_wire"] = ms_summary(delays)
            finally:
                stop.set()
                node.join(timeout=10)
                publisher.undeclare()
    with emulated_bus(transport) as (bus_config, tap):
        config = CanBaseConfig(bus=bus_config)
        bus = config.bus.open()
        try:
            base = CanBase(config, bus)
            base.start(time.monotonic())
            delays = []
            for index in range(samples):
                which = (index + 1) % 2
                start = time.perf_counter()
                base.command(CmdVel(speeds[which], 0.0), time.monotonic())
                delay = tap.first_after(start, 1.0)
                if delay is not None:
                    delays.append(delay)
                _settle(base, PAUSE_S)
            results["driver_to_wire"] = ms_summary(delays)
        finally:
            bus.shutdown()
    return results


def _publish_until(publisher: zenoh.Publisher, tap: WireTap, speed: float) -> bool:
    """Publish ``speed`` and tell whether the driver put a changed frame on the bus for it."""
    start = time.perf_counter()
    publisher.put(encode(CmdVel(speed, 0.0)))
    seen = tap.first_after(start, 0.05) is not None
    publisher.put(encode(CmdVel(0.0, 0.0)))
    time.sleep(PAUSE_S)
    return seen


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def _settle(base: CanBase, seconds: float) -> None:
    """Run the base's receive and periodic step for ``seconds``, as its node would."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        base.receive(0.005, time.monotonic)
        base.step(time.monotonic())


def _wait(condition: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
    return False


# -- sonar ---------------------------------------------------------------------------------


def sonar_rate_and_age(seconds: float) -> dict[str, float | dict[str, float]]:
    """Scans per second and cycle-written -> scan-published age over ``seconds``."""
    config = SonarDriverConfig()
    ring = SonarRingPty(config.geometry())
    reader = SonarRingReader(SonarDriverConfig(port=ring.path))
    written: dict[int, float] = {}
    stop = threading.Event()

    def emit() -> None:
        cycle = 0
        next_time = time.monotonic()
        while not stop.is_set():
            ranges = [1.0 + 0.01 * (cycle % 300)] + [2.0] * (N_SONARS - 1)
            scan = SonarScan(
                ranges=ranges,
                ages=[0.0] * N_SONARS,
                valid=[True] * N_SONARS,
                max_range=5.0,
                stamp=0.0,
            )
            written[cycle % 300] = time.monotonic()
            ring.send_scan(scan, cycle * 100)
            cycle += 1
            next_time += 0.1
            stop.wait(max(0.0, next_time - time.monotonic()))

    thread = threading.Thread(target=emit, daemon=True)
    ages: list[float] = []
    oldest: list[float] = []
    scans = 0
    try:
        thread.start()
        start = time.monotonic()
        first: float | None = None
        while time.monotonic() - start < seconds:
            scan = reader.poll(0.05, time.monotonic)
            if scan is None or not all(scan.valid):
                continue
            scans += 1
            first = scan.stamp if first is None else first
            cycle = round((scan.ranges[0] - 1.0) / 0.01)
            if cycle in written:
                ages.append(scan.stamp - written[cycle])
            oldest.append(max(scan.ages))
        span = time.monotonic() - (first if first is not None else start)
    finally:
        stop.set()
        thread.join(timeout=5)
        reader.close()
        ring.close()
    return {
        "scan_rate_hz": scans / span if span > 0 else 0.0,
        "cycle_to_scan": ms_summary(ages),
        "oldest_reading_age": ms_summary(oldest),
        "bad_data": float(reader.stats.bad_data + reader.stats.crc_errors),
    }


# -- camera --------------------------------------------------------------------------------


def camera_time(frames: int, out: Path) -> dict[str, dict[str, float]]:
    """Segmentation time per 640x480 frame, and the frame-file pipeline's time per frame."""
    world = World(seed=0)
    renderer = FrameRenderer(seed=0)
    rng = np.random.default_rng(0)
    images = []
    for _ in range(16):
        pose = Pose(
            float(rng.uniform(0.5, 1.5)),
            float(rng.uniform(1.0, 3.0)),
            float(rng.uniform(-0.6, 0.6)),
        )
        world.reset(robot=pose, box=Pose(2.0, 2.0, 0.0))
        images.append(renderer.render(world))
    segmenter = BlobSegmenter()
    times = []
    for index in range(frames):
        start = time.perf_counter()
        segmenter.segment(images[index % len(images)])
        times.append(time.perf_counter() - start)
    writer = FrameFileWriter(out / "bench.frame")
    pipeline = CameraPipeline(FrameFileSource(writer.path), BlobSegmenter())
    through = []
    try:
        for index in range(min(frames, 200)):
            start = time.perf_counter()
            writer.write(images[index % len(images)], time.monotonic())
            if pipeline.poll(0.5) is not None:
                through.append(time.perf_counter() - start)
    finally:
        pipeline.close()
        writer.close()
    return {"segment_640x480": ms_summary(times), "write_read_segment": ms_summary(through)}


def main(argv: list[str]) -> int:
    """Run the three measurements, print them and write ``DIR/drivers.json``."""
    parser = argparse.ArgumentParser(prog="sspql bench drivers", description=__doc__)
    parser.add_argument("--out", type=Path, required=True, help="directory for drivers.json")
    parser.add_argument("--samples", type=int, default=300, help="commands per CAN transport")
    parser.add_argument("--sonar-seconds", type=float, default=5.0)
    parser.add_argument("--frames", type=int, default=500)
    args = parser.parse_args(argv)
    try:
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    results: dict[str, object] = {
        "can_virtual": can_latency("virtual", args.samples),
        "can_slcan_pty": can_latency("slcan", args.samples),
        "sonar": sonar_rate_and_age(args.sonar_seconds),
        "camera": camera_time(args.frames, args.out),
    }
    (args.out / "drivers.json").write_text(json.dumps(results, indent=2) + "\n")
    print(table(results))
    print(f"wrote {args.out / 'drivers.json'}")
    return 0


ROWS = (
    ("can_virtual", "zenoh_to_wire", "CAN virtual: cmd_vel -> frame on the bus"),
    ("can_virtual", "driver_to_wire", "CAN virtual: driver's share"),
    ("can_slcan_pty", "zenoh_to_wire", "CAN SLCAN pty: cmd_vel -> frame on the wire"),
    ("can_slcan_pty", "driver_to_wire", "CAN SLCAN pty: driver's share"),
    ("sonar", "cycle_to_scan", "sonar: cycle written -> scan published"),
    ("sonar", "oldest_reading_age", "sonar: oldest reading's age in a scan"),
    ("camera", "segment_640x480", "camera: segment a 640x480 frame"),
    ("camera", "write_read_segment", "camera: frame file write, read, segment"),
)
"""The timed figures of ``drivers.json`` as table rows: (section, key, label)."""


def table(results: dict[str, Any]) -> str:
    """The figures as a table (milliseconds), then the sonar's scan rate and bad data."""
    width = max(len(label) for *_, label in ROWS)
    lines = [f"{'':<{width}}  {'n':>5}  {'p50 ms':>8}  {'p90 ms':>8}  {'p99 ms':>8}  "
             f"{'max ms':>8}"]
    for section, key, label in ROWS:
        s = results[section][key]
        lines.append(f"{label:<{width}}  {s['n']:>5}  {s['p50_ms']:>8.3f}  {s['p90_ms']:>8.3f}  "
                     f"{s['p99_ms']:>8.3f}  {s['max_ms']:>8.3f}")
    sonar = results["sonar"]
    lines.append(f"sonar: {sonar['scan_rate_hz']:.2f} scans/s, {sonar['bad_data']:.0f} bad "
                 "messages")
    return "\n".join(lines)
