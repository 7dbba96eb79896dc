"""``sspql bench fault-nodes``: faults injected into every node and driver, as numbers.

Real node processes on loopback Zenoh, as deployed, watched by this process's own Zenoh peer:
the simulated set-up (``sspql sim-base`` and ``sspql controller`` in real time) and the
hardware-in-the-loop one of ``config/hil.toml`` (``sspql emulator hil-world``, the three
drivers, the controller).

- **pause**: each node SIGSTOPped for ``pause_s``, then SIGCONTed: whether and when the
  controller paused, how far the robot moved meanwhile (the simulator's ground truth) and when
  it stood still, how long after SIGCONT the controller commands and learns again, and
  whether any process died.
- **kill**: each driver (and the simulated base) SIGKILLed and, once the controller has
  noticed, restarted: the time from the restart until the controller commands and learns.
- **unplug**: the sonar ring, the SLCAN adapter and the camera pulled (their emulators, in
  this process, close the device and remove its link) for ``unplugged_s`` and plugged back
  under a new device node behind the same link; the driver processes are configured by the
  links: time from the replug until data flows again (a complete fresh sonar scan, odometry
  that moves under ``cmd_vel``, camera blobs).
- **garbage**: malformed samples (random bytes, truncated and bit-flipped encodings, other
  message types, missing, extra and mistyped fields, NaN and infinities, over-long lists,
  oversized payloads; every one refused by :func:`interfaces.codec.decode`) on each key the
  controller and the base subscribe to, the lockstep frame to a lockstep controller: crashes,
  and the nodes' own drop counts against what was sent; learning goes on meanwhile.
- **can_frames**: random CAN frames (any id, length and data; remote and error frames; our
  axes' heartbeats and encoder estimates with random payloads, NaN included) into a can-base
  driver node on a ``virtual`` bus beside the ODrive emulator (commands to the emulated axes
  left out, so the emulator stays sane): crashes and the driver's counters.
- **mavlink_bytes**: random bytes, MAVLink 2 frames with random payloads and a correct CRC,
  and corrupted frames into a sonar driver node on a pseudo-terminal between good scans:
  crashes, counters, and whether complete scans follow.

A crash is a node process that exits, an exception out of a driver's loop or receive thread,
or a driver lifecycle error. ``--quick`` runs each part briefly (the test suite's version).
Results: ``DIR/fault_nodes.json`` and a table on stdout; each process logs to ``DIR/logs``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
import signal
import struct
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import msgspec
import numpy as np

from bench.stats import summary
from drivers.can_base import CanBase, CanBaseConfig, CanBaseDriver, CanBusConfig
from drivers.frames import FrameFileWriter
from drivers.mavlink import mavlink
from drivers.odrive import Cmd, arbitration_id
from drivers.runner import DriverComponent, run_driver
from drivers.sonar import SonarDriver
from drivers.sonar_config import SonarDriverConfig
from interfaces.codec import MAX_PAYLOAD_BYTES, MessageError, decode, encode
from interfaces.keys import Keys
from interfaces.messages import (
    N_SONARS,
    BlobList,
    CmdVel,
    ControllerState,
    EpisodeRequest,
    EStop,
    Fault,
    Message,
    NodeStatus,
    Odometry,
    SimFrame,
    SimTruth,
    SonarScan,
)
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.peer import Arrivals, Peer
from runtime.processes import free_port
from sim.emulators.odrive import OdrivePair
from sim.emulators.pty import point_link
from sim.emulators.slcan import SlcanPty
from sim.emulators.sonar_ring import SonarRingPty
from sim.launch import Child
from sim.render import FrameRenderer
from sim.world import Pose, World

HIL_CONFIG = Path(__file__).resolve().parent.parent / "config" / "hil.toml"
START_S = 90.0
"""Longest a set-up may take until the controller learns (imports on two loaded cores)."""
RECENT_S = 5.0
"""A learning step this recent means the controller is learning."""
LEARN_S = 30.0
"""Longest wait for the controller to notice a fault, command or learn again."""
RESUME_S = 60.0
"""Longest wait for learning once the base was re-armed."""
DATA_S = 30.0
"""Longest wait for a replugged device's data."""
MOVED_M = 1e-3
"""Position change (m) between ground-truth samples that counts as moving."""


@dataclass(frozen=True, slots=True)
class Plan:
    """How much of each fault: durations in s, counts per node, key or device."""

    pause_s: float
    kills: int
    unplugs: int
    unplugged_s: float
    garbage_per_key: int
    can_frames: int
    mavlink_bytes: int
    hil: bool
    """Whether the HIL set-up's nodes are paused and killed too (five more processes)."""


FULL = Plan(pause_s=2.0, kills=3, unplugs=5, unplugged_s=1.0, garbage_per_key=10_000,
            can_frames=100_000, mavlink_bytes=2_000_000, hil=True)  # fmt: skip
QUICK = Plan(pause_s=1.5, kills=1, unplugs=1, unplugged_s=0.5, garbage_per_key=200,
             can_frames=2_000, mavlink_bytes=20_000, hil=False)  # fmt: skip


# -- starting and watching nodes -----------------------------------------------------------


class Nodes:
    """Node processes by name (``sspql <args>``), restartable, all stopped on exit."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self.commands: dict[str, list[str]] = {}
        self.starts: dict[str, int] = {}

    def __enter__(self) -> Nodes:
        return self

    def __exit__(self, *_exc: object) -> None:
        for name in sorted(self.children, key=lambda n: n != "controller"):  # controller first
            self.children[name].stop()

    def start(self, name: str, *args: str) -> None:
        """Start (or restart) node ``name``; each start logs to its own file."""
        self.commands[name] = list(args)
        self.starts[name] = self.starts.get(name, 0) + 1
        log = self.logs / f"{name}-{self.starts[name]}.log"
        self.children[name] = Child(name, list(args), log)

    def restart(self, name: str) -> None:
        """Start ``name`` again with its command line (after it was killed)."""
        self.children[name].stop()
        self.start(name, *self.commands[name])

    def signal(self, name: str, sig: signal.Signals) -> None:
        """Send ``sig`` to the node's process group."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.children[name].process.pid, sig)

    def dead(self) -> list[str]:
        """Nodes whose process has exited."""
        return sorted(name for name, child in self.children.items() if child.exited() is not None)


class Progress:
    """The controller's state and the simulator's truth, as this bench watches them, and the
    e-stop release that re-arms a base latched by a fault (what an operator would do)."""

    def __init__(self, observer: Peer, keys: Keys) -> None:
        self.observer = observer
        self.keys = keys
        self.states = observer.arrivals(keys.controller_state, ControllerState)
        self.truths = observer.arrivals(keys.sim_truth, SimTruth)
        self.spontaneous_rearms = 0
        """Re-arms needed before a fault was injected (a heartbeat late under load)."""

    def step(self) -> int:
        """Learning steps so far (0 before the first state)."""
        states = self.observer.copy(self.states)
        return states[-1][1].step if states else 0

    def first(self, since: float, match: Callable[[ControllerState], bool],
              timeout: float, until: float = math.inf) -> float | None:  # fmt: skip
        """Seconds from ``since`` to the first state in [since, until] that ``match``es,
        waiting up to ``timeout`` s for one; None if none came."""

        def found(states: list[tuple[float, ControllerState]]) -> float | None:
            return next((t - since for t, s in states if since <= t <= until and match(s)), None)

        self.observer.until(lambda: found(self.states) is not None, timeout)
        return found(self.observer.copy(self.states))

    def learning(self, since: float, timeout: float = LEARN_S) -> float | None:
        """Seconds from ``since`` to the first learning step after it (None within
        ``timeout`` s)."""
        steps = [s.step for t, s in self.observer.copy(self.states) if t < since]
        step = steps[-1] if steps else 0
        return self.first(since, lambda s: s.step > step, timeout)

    def release(self) -> None:
        """Publish an e-stop release: it re-arms a base that a fault latched."""
        self.observer.put(self.keys.estop, encode(EStop(engaged=False)))

    def ready(self) -> None:
        """Go on once the controller learns (a step in the last :data:`RECENT_S` s, or the
        next one), re-arming the base once if it stalls (counted)."""
        states = self.observer.copy(self.states)
        changes = [t for (_, a), (t, b) in zip(states, states[1:], strict=False)
                   if b.step > a.step]  # fmt: skip
        if changes and time.monotonic() - changes[-1] < RECENT_S:
            return
        if self.learning(time.monotonic()) is None:
            self.spontaneous_rearms += 1
            self.release()
            if self.learning(time.monotonic(), RESUME_S) is None:
                raise RuntimeError("the controller does not learn, even after a re-arm")

    def resumed(self, since: float) -> dict[str, Any]:
        """Seconds from ``since`` until the controller commands and learns again; when it
        does not learn, the base is re-armed and the time from that release is given."""
        result: dict[str, Any] = {
            "commanding_after_s": self.first(since, lambda s: not s.paused, LEARN_S),
            "learning_after_s": self.learning(since),
            "rearm_needed": False,
        }
        if result["learning_after_s"] is None:
            released = time.monotonic()
            self.release()
            result["rearm_needed"] = True
            result["learning_after_rearm_s"] = self.learning(released, RESUME_S)
        return result

    def motion(self, start: float, end: float) -> dict[str, float | None]:
        """How far the true robot went between ``start`` and ``end`` (m) and turned (rad),
        and after how long it stood still (no sample :data:`MOVED_M` from the one before) for
        the rest of that window; None without truth meanwhile. The heading is left out of
        "still": on the world's uneven floor it jitters while the motors coast down."""
        samples = [(t, s) for t, s in self.observer.copy(self.truths) if start <= t <= end]
        times, window = [t for t, _ in samples], [s for _, s in samples]
        if len(window) < 2:
            return {"moved_m": None, "turned_rad": None, "still_after_s": None}
        first, last = window[0], window[-1]
        still_since = times[0]
        for a, b, t in zip(window, window[1:], times[1:], strict=False):
            if max(abs(b.robot_x - a.robot_x), abs(b.robot_y - a.robot_y)) > MOVED_M:
                still_since = t
        turned = math.remainder(last.robot_theta - first.robot_theta, math.tau)
        return {"moved_m": math.hypot(last.robot_x - first.robot_x, last.robot_y - first.robot_y),
                "turned_rad": abs(turned), "still_after_s": still_since - start}  # fmt: skip


# -- the set-ups ---------------------------------------------------------------------------


@contextlib.contextmanager
def sim_setup(logs: Path) -> Iterator[tuple[Nodes, Progress, dict[str, str]]]:
    """Base and controller in real time, learning; the observer connects to both."""
    endpoints = {"base": loopback(free_port()), "controller": loopback(free_port())}
    with Nodes(logs) as nodes:
        nodes.start("sim-base", "sim-base", "--listen", endpoints["base"], "--mode", "realtime",
                    "--deadman", "0.5")  # fmt: skip
        nodes.start("controller", "controller", "--connect", endpoints["base"], "--listen",
                    endpoints["controller"], "--mode", "realtime")  # fmt: skip
        with Peer(ZenohConfig(connect=list(endpoints.values()))) as observer:
            progress = Progress(observer, Keys("sim"))
            if progress.learning(time.monotonic(), START_S) is None:
                raise RuntimeError(f"the simulated set-up never learned (logs in {logs})")
            yield nodes, progress, endpoints


DRIVERS = ("can-base", "sonar", "camera")


def hil_config(directory: Path, devices: str) -> Path:
    """``config/hil.toml`` with its device paths in ``directory/devices`` (given relative to
    the file, as the drivers resolve them), written to ``directory/hil.toml``."""
    text = HIL_CONFIG.read_text()
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "hil.toml"
    path.write_text(text.replace("../runs/hil/", f"{devices}/"))
    return path


@contextlib.contextmanager
def hil_setup(out: Path) -> Iterator[tuple[Nodes, Progress, dict[str, Arrivals[NodeStatus]]]]:
    """The HIL deployment (emulator, three drivers, controller), learning; the drivers
    connect to the observer too (their status, the e-stop release)."""
    config = hil_config(out / "hil", "devices")
    hub, observed = loopback(free_port()), loopback(free_port())
    keys = Keys("hil")
    with Nodes(out / "logs" / "hil") as nodes, Peer(ZenohConfig(listen=[observed])) as observer:
        progress = Progress(observer, keys)
        status = {name: observer.arrivals(keys.status(name), NodeStatus) for name in DRIVERS}
        nodes.start("controller", "controller", "--robot", "hil", "--mode", "realtime",
                    "--drivers", ",".join(DRIVERS), "--listen", hub,
                    "--connect", observed)  # fmt: skip
        ports = out / "hil" / "ports.json"
        ports.unlink(missing_ok=True)
        nodes.start("hil-world", "emulator", "hil-world", "--config", str(config),
                    "--ports-file", str(ports), "--connect", hub,
                    "--connect", observed)  # fmt: skip
        deadline = time.monotonic() + START_S
        while not ports.exists():  # a file another process writes: nothing to block on
            if time.monotonic() > deadline or nodes.dead():
                raise RuntimeError(f"hil-world did not start (logs in {nodes.logs})")
            time.sleep(0.1)
        for driver in DRIVERS:
            nodes.start(driver, "driver", driver, "--config", str(config), "--connect", hub,
                        "--connect", observed)  # fmt: skip
        if progress.learning(time.monotonic(), START_S) is None:
            raise RuntimeError(f"the HIL set-up never learned (logs in {nodes.logs})")
        yield nodes, progress, status


# -- pause and kill ------------------------------------------------------------------------


def pause(nodes: Nodes, progress: Progress, name: str, pause_s: float) -> dict[str, Any]:
    """SIGSTOP ``name`` for ``pause_s`` s, SIGCONT it; what the controller and robot did."""
    progress.ready()
    stopped = time.monotonic()
    nodes.signal(name, signal.SIGSTOP)
    time.sleep(pause_s)  # the fault itself: the node stays stopped this long
    continued = time.monotonic()
    nodes.signal(name, signal.SIGCONT)
    resumed = progress.resumed(continued)
    until = continued + (resumed["commanding_after_s"] or 0.0)  # a pause it noticed late too
    paused = progress.first(stopped, lambda s: s.paused, 0.0, until)
    reason = next((s.reason for t, s in progress.observer.copy(progress.states)
                   if stopped <= t <= until and s.paused), "")  # fmt: skip
    return {
        "node": name,
        "stopped_s": continued - stopped,
        "controller_paused_after_s": paused,
        "pause_reason": reason,
        **progress.motion(stopped, continued),
        **resumed,
        "died": nodes.dead(),
    }


def kill(nodes: Nodes, progress: Progress, name: str) -> dict[str, Any]:
    """SIGKILL ``name``; once the controller has paused, start it again."""
    progress.ready()
    killed = time.monotonic()
    nodes.signal(name, signal.SIGKILL)
    noticed = progress.first(killed, lambda s: s.paused, LEARN_S)
    restarted = time.monotonic()
    nodes.restart(name)
    return {"node": name, "controller_paused_after_s": noticed, **progress.resumed(restarted),
            "died": [n for n in nodes.dead() if n != name]}  # fmt: skip


def sim_faults(out: Path, plan: Plan) -> dict[str, Any]:
    """In the simulated set-up: controller and base paused, the base killed ``plan.kills``
    times, then the malformed samples."""
    results: dict[str, Any] = {"pause": [], "kill": []}
    with sim_setup(out / "logs" / "sim") as (nodes, progress, endpoints):
        for name in ("controller", "sim-base"):
            results["pause"].append({"setup": "sim", **pause(nodes, progress, name, plan.pause_s)})
        for _ in range(plan.kills):
            results["kill"].append({"setup": "sim", **kill(nodes, progress, "sim-base")})
        results["garbage"] = garbage(nodes, progress, endpoints, plan.garbage_per_key)
        results["spontaneous_rearms"] = {"sim": progress.spontaneous_rearms}
    return results


def hil_faults(out: Path, plan: Plan) -> dict[str, Any]:
    """In the HIL set-up: every node paused, every driver killed ``plan.kills`` times; the
    drivers' last status lines (their counters) at the end."""
    results: dict[str, Any] = {"pause": [], "kill": []}
    with hil_setup(out) as (nodes, progress, status):
        for name in ("controller", *DRIVERS, "hil-world"):
            results["pause"].append({"setup": "hil", **pause(nodes, progress, name, plan.pause_s)})
        for name in DRIVERS:
            for _ in range(plan.kills):
                results["kill"].append({"setup": "hil", **kill(nodes, progress, name)})
        results["spontaneous_rearms"] = {"hil": progress.spontaneous_rearms}
        results["driver_status"] = {name: samples[-1][1].state if samples else ""
                                    for name, samples in status.items()}  # fmt: skip
    return results


# -- unplugging ----------------------------------------------------------------------------


class Devices:
    """The three devices of the HIL set-up, emulated in this process behind links in
    ``directory``: the sonar ring and the SLCAN adapter (with the ODrive pair) on ptys, the
    camera as a frame file. One thread serves them; :meth:`unplug` and :meth:`replug` pull a
    device and bring it back under a new node name."""

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.directory = directory.resolve()  # the camera link's target must be absolute
        self.sonar = SonarRingPty(SonarDriverConfig().geometry(), link=directory / "sonar.tty")
        self.can = SlcanPty(link=directory / "can.tty")
        self.odrive = OdrivePair(self.can, (0, 1))
        self.camera_link = directory / "camera.frame"
        world = World(seed=0)
        world.reset(robot=Pose(1.0, 2.0, 0.0), box=Pose(2.0, 2.0, 0.0))
        self.image = FrameRenderer(seed=0).render(world)  # the box, in view
        self.camera: FrameFileWriter | None = None
        self.camera_files = 0
        self.plugged = {"sonar": True, "can-base": True, "camera": True}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._plug_camera()
        self._thread = threading.Thread(target=self._serve, name="devices", daemon=True)
        self._thread.start()

    def node(self, device: str) -> str:
        """The node behind the device's link now."""
        return {"sonar": self.sonar.path, "can-base": self.can.path,
                "camera": str(self.camera.path if self.camera else "")}[device]  # fmt: skip

    def unplug(self, device: str) -> None:
        with self._lock:
            self.plugged[device] = False
            if device == "sonar":
                self.sonar.unplug()
            elif device == "can-base":
                self.can.unplug()
            elif self.camera is not None:
                self.camera_link.unlink(missing_ok=True)
                self.camera.close()
                self.camera = None

    def replug(self, device: str) -> None:
        with self._lock:
            if device == "sonar":
                self.sonar.replug()
            elif device == "can-base":
                self.can.replug()
            else:
                self._plug_camera()
            self.plugged[device] = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.sonar.close()
        self.can.shutdown()
        if self.camera is not None:
            self.camera.close()
        self.camera_link.unlink(missing_ok=True)

    def _plug_camera(self) -> None:
        self.camera_files += 1
        self.camera = FrameFileWriter(self.directory / f"camera-{self.camera_files}.frame")
        point_link(self.camera_link, str(self.camera.path))

    def _serve(self) -> None:
        scan = SonarScan(ranges=[2.0] * N_SONARS, ages=[0.0] * N_SONARS,
                         valid=[True] * N_SONARS, max_range=5.0, stamp=0.0)  # fmt: skip
        next_scan = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                now = time.monotonic()
                if self.plugged["can-base"]:
                    while (frame := self.can.recv(timeout=0.0)) is not None:
                        self.odrive.handle(frame)
                    self.odrive.advance(now)
                if now >= next_scan:
                    next_scan = now + 0.1
                    if self.plugged["sonar"]:
                        self.sonar.send_scan(scan, int(now * 1e3))
                    if self.camera is not None:
                        self.camera.write(self.image, now)
            self._stop.wait(0.001)


def unplugging(out: Path, plan: Plan) -> list[dict[str, Any]]:
    """Each device pulled and replugged ``plan.unplugs`` times under a new node name, its
    driver a process configured by the link; replug to data flowing again (s)."""
    directory = out / "devices"
    config = hil_config(directory / "config", "../dev")
    endpoint = loopback(free_port())
    keys = Keys("hil")
    devices = Devices(directory / "dev")
    results = []
    try:
        with (
            Nodes(out / "logs" / "devices") as nodes,
            Peer(ZenohConfig(listen=[endpoint])) as observer,
        ):
            scans = observer.arrivals(keys.sonar_ranges, SonarScan)
            odometry = observer.arrivals(keys.odom, Odometry)
            blobs = observer.arrivals(keys.camera_blobs, BlobList)
            flowing: dict[str, Callable[[float], bool]] = {
                "sonar": lambda since: any(t >= since and all(s.valid) for t, s in scans),
                "can-base": lambda since: _moved_since(odometry, since),
                "camera": lambda since: any(t >= since and b.blobs for t, b in blobs),
            }
            for driver in DRIVERS:
                nodes.start(driver, "driver", driver, "--config", str(config), "--connect",
                            endpoint)  # fmt: skip
            with _driving(observer, keys):
                for device in DRIVERS:
                    if not observer.until(functools.partial(flowing[device], 0.0), START_S):
                        raise RuntimeError(f"no data from {device} (logs in {nodes.logs})")
                    results.append({"device": device, "unplugged_s": plan.unplugged_s,
                                    **replugs(devices, device, observer, flowing[device], plan),
                                    "died": nodes.dead()})  # fmt: skip
    finally:
        devices.close()
    return results


def replugs(devices: Devices, device: str, observer: Peer,
            flowing: Callable[[float], bool], plan: Plan) -> dict[str, Any]:  # fmt: skip
    """Unplug and replug ``device`` ``plan.unplugs`` times; seconds from each replug until
    ``flowing(replug time)`` (data since then), and the nodes it had."""
    times, seen = [], [devices.node(device)]
    for _ in range(plan.unplugs):
        devices.unplug(device)
        time.sleep(plan.unplugged_s)  # the fault: unplugged this long
        replugged = time.monotonic()
        devices.replug(device)
        seen.append(devices.node(device))
        if observer.until(functools.partial(flowing, replugged), DATA_S):
            times.append(time.monotonic() - replugged)
    return {"replug_to_data_s": summary(times, (50,), unit="s") if times else None,
            "recovered": len(times), "replugs": plan.unplugs, "nodes": seen}  # fmt: skip


def _moved_since(samples: list[tuple[float, Odometry]], since: float) -> bool:
    """True if two successive odometry samples after ``since`` differ in pose (encoders
    arrive; odometry from the last known positions does not move)."""
    later = [o for t, o in samples if t >= since]
    poses = [(o.x, o.y, o.theta) for o in later]
    return any(a != b for a, b in zip(poses, poses[1:], strict=False))


@contextlib.contextmanager
def _driving(observer: Peer, keys: Keys) -> Iterator[None]:
    """Publish a slow forward ``cmd_vel`` at 20 Hz meanwhile (so odometry moves)."""
    stop = threading.Event()

    def drive() -> None:
        while not stop.wait(0.05):
            observer.put(keys.cmd_vel, encode(CmdVel(linear=0.05, angular=0.0)))

    thread = threading.Thread(target=drive, name="cmd_vel", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


# -- malformed samples ---------------------------------------------------------------------


def examples(stamp: float) -> dict[type[Message], Message]:
    """A valid message of each type a node subscribes to, to corrupt."""
    odom = Odometry(x=1.0, y=1.0, theta=0.0, linear=0.2, angular=0.0, stamp=stamp)
    sonar = SonarScan(ranges=[1.0] * N_SONARS, ages=[0.0] * N_SONARS, valid=[True] * N_SONARS,
                      max_range=5.0, stamp=stamp)  # fmt: skip
    blobs = BlobList(blobs=[], stamp=stamp)
    truth = SimTruth(episode=0, tick=0, box_in_goal=True, robot_x=1.0, robot_y=1.0,
                     robot_theta=0.0, box_x=2.0, box_y=2.0, box_theta=0.0, stamp=stamp)  # fmt: skip
    return {
        CmdVel: CmdVel(linear=0.3, angular=0.5, tick=1, stamp=stamp),
        EStop: EStop(engaged=False),
        EpisodeRequest: EpisodeRequest(episode=1, reason="start"),
        Odometry: odom,
        SonarScan: sonar,
        BlobList: blobs,
        SimTruth: truth,
        Fault: Fault(source="can-base", message="x", active=False, stamp=stamp),
        SimFrame: SimFrame(tick=0, odom=odom, sonar=sonar, blobs=blobs, truth=truth),
    }


MUTATIONS = ("random", "truncated", "flipped", "other_type", "missing", "extra", "mistyped",
             "non_finite", "long_list", "oversized", "empty")  # fmt: skip


def malformed(example: Message, rng: np.random.Generator, others: list[Message]) -> bytes:
    """One payload that :func:`decode` refuses where ``example``'s type is expected (drawn
    again until it is refused: a random mutation may happen to be valid)."""
    kind = type(example)
    valid = encode(example)
    fields = msgspec.structs.asdict(example)
    while True:
        mutation = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
        raw = msgspec.msgpack.encode
        if mutation == "random":
            payload = rng.bytes(int(rng.integers(1, 256)))
        elif mutation == "truncated":
            payload = valid[: int(rng.integers(0, len(valid)))]
        elif mutation == "flipped":
            data = bytearray(valid)
            for index in rng.integers(0, len(data), int(rng.integers(1, 4))):
                data[index] ^= int(rng.integers(1, 256))
            payload = bytes(data)
        elif mutation == "other_type":
            payload = encode(others[int(rng.integers(len(others)))])
        elif mutation == "missing":
            name = list(fields)[int(rng.integers(len(fields)))]
            payload = raw({k: v for k, v in fields.items() if k != name})
        elif mutation == "extra":
            payload = raw({**fields, f"x{int(rng.integers(1000))}": 1.0})
        elif mutation == "mistyped":
            name = list(fields)[int(rng.integers(len(fields)))]
            payload = raw({**fields, name: ["not", {"a": "value"}]})
        elif mutation == "non_finite":
            payload = _non_finite(example, rng)
        elif mutation == "long_list":
            lists = {k: [0.0] * 1000 for k, v in fields.items() if isinstance(v, list)}
            payload = raw({**fields, **(lists or {"ranges": [0.0] * 1000})})
        elif mutation == "oversized":
            payload = b"\x00" * (MAX_PAYLOAD_BYTES + 1 + int(rng.integers(1000)))
        else:
            payload = b""
        try:
            decode(payload, kind)
        except MessageError:
            return payload


def _non_finite(example: Message, rng: np.random.Generator) -> bytes:
    """``example`` with a float field (nested ones included) NaN or infinite."""
    value = [math.nan, math.inf, -math.inf][int(rng.integers(3))]
    fields = msgspec.structs.asdict(example)
    floats = [k for k, v in fields.items() if isinstance(v, float)]
    nested = [k for k, v in fields.items() if isinstance(v, Message)]
    if nested and (not floats or rng.random() < 0.5):
        name = nested[int(rng.integers(len(nested)))]
        inner = msgspec.structs.asdict(fields[name])
        numbers = [k for k, v in inner.items() if isinstance(v, float)] or list(inner)[:1]
        fields[name] = {**inner, numbers[int(rng.integers(len(numbers)))]: value}
    elif floats:
        fields[floats[int(rng.integers(len(floats)))]] = value
    else:
        return b"\xcb" + struct.pack(">d", value)  # a bare float where a map belongs
    return msgspec.msgpack.encode({k: msgspec.structs.asdict(v) if isinstance(v, Message) else v
                                   for k, v in fields.items()})  # fmt: skip


def garbage(nodes: Nodes, progress: Progress, endpoints: dict[str, str], per_key: int,
            seed: int = 7) -> dict[str, Any]:  # fmt: skip
    """``per_key`` malformed samples on every key the learning controller and base of the
    simulated set-up subscribe to, the lockstep frame to a lockstep controller (of another
    robot, started here); each node's drop count (its status) against what was sent."""
    rng = np.random.default_rng(seed)
    sim, lockstep = Keys("sim"), Keys("other-lockstep")
    samples = examples(stamp=1.0)
    targets: dict[str, tuple[str, type[Message]]] = {  # key -> (node whose status counts it, type)
        sim.cmd_vel: ("sim-base", CmdVel), sim.estop: ("sim-base", EStop),
        sim.sim_reset: ("sim-base", EpisodeRequest), sim.odom: ("controller", Odometry),
        sim.sonar_ranges: ("controller", SonarScan), sim.camera_blobs: ("controller", BlobList),
        sim.sim_truth: ("controller", SimTruth), sim.faults: ("controller", Fault),
        lockstep.sim_frame: ("lockstep", SimFrame),
    }  # fmt: skip
    observer = progress.observer
    lock_endpoint = loopback(free_port())
    nodes.start("lockstep", "controller", "--robot", lockstep.robot, "--connect",
                endpoints["base"], "--listen", lock_endpoint)  # fmt: skip
    with Peer(ZenohConfig(connect=[lock_endpoint])) as lock_observer:
        statuses = {
            "sim-base": observer.arrivals(sim.status("sim-base"), NodeStatus),
            "controller": observer.arrivals(sim.status("controller"), NodeStatus),
            "lockstep": lock_observer.arrivals(lockstep.status("controller"), NodeStatus),
        }
        if not observer.until(lambda: all(statuses.values()), START_S):
            raise RuntimeError(f"the lockstep controller did not start (logs in {nodes.logs})")
        baseline = {key: _dropped(statuses[node], key) for key, (node, _) in targets.items()}
        progress.ready()
        steps_before, started = progress.step(), time.monotonic()
        sent = {key: 0 for key in targets}
        batch = 500  # per key and round: a node's inbox holds 4096
        while any(count < per_key for count in sent.values()):
            for key, (_, kind) in targets.items():
                unlike = [m for m in samples.values() if type(m) is not kind]
                for _ in range(min(batch, per_key - sent[key])):
                    payload = malformed(samples[kind], rng, unlike)
                    if key == sim.sim_reset:
                        observer.session.get(key, handler=lambda _reply: None,
                                             payload=payload, timeout=2.0)  # fmt: skip
                    elif key == lockstep.sim_frame:  # peers do not route: to it directly
                        lock_observer.put(key, payload)
                    else:
                        observer.put(sim.fault("bench") if key == sim.faults else key, payload)
                    sent[key] += 1

            def counted() -> bool:
                return all(_dropped(statuses[node], key) - baseline[key] >= sent[key]
                           for key, (node, _) in targets.items())  # fmt: skip

            if not observer.until(counted, LEARN_S):
                break  # reported below: fewer dropped than sent
        seconds = time.monotonic() - started
        learned_after = progress.learning(time.monotonic())
        per_node = {key: {"node": node, "sent": sent[key],
                          "dropped": _dropped(statuses[node], key) - baseline[key]}
                    for key, (node, _) in targets.items()}  # fmt: skip
    return {"per_key": per_node, "seconds": seconds, "mutations": list(MUTATIONS),
            "learning_steps_meanwhile": progress.step() - steps_before,
            "learning_after_s": learned_after, "died": nodes.dead()}  # fmt: skip


def _dropped(statuses: list[tuple[float, NodeStatus]], key: str) -> int:
    return statuses[-1][1].dropped.get(key, 0) if statuses else 0


# -- random CAN frames and MAVLink bytes into in-process driver nodes ----------------------


class Crashes:
    """Exceptions out of threads and driver lifecycle errors while the block runs."""

    def __init__(self) -> None:
        self.found: list[str] = []
        self._hook = threading.excepthook
        self._handler = logging.Handler(logging.ERROR)
        self._handler.emit = self._record  # type: ignore[method-assign]

    def _record(self, record: logging.LogRecord) -> None:
        if "error in state" in record.getMessage():
            self.found.append(record.getMessage())

    def __enter__(self) -> Crashes:
        def hook(args: threading.ExceptHookArgs) -> None:
            thread = args.thread.name if args.thread else "?"
            self.found.append(f"thread {thread}: {args.exc_type.__name__}: {args.exc_value}")

        threading.excepthook = hook
        logging.getLogger("drivers.lifecycle").addHandler(self._handler)
        return self

    def __exit__(self, *_exc: object) -> None:
        threading.excepthook = self._hook
        logging.getLogger("drivers.lifecycle").removeHandler(self._handler)


@contextlib.contextmanager
def driver_node(component: DriverComponent, name: str) -> Iterator[threading.Thread]:
    """``component`` as node ``name`` (robot ``fuzz``) on a thread, connected to a session of
    this process; stopped on exit."""
    endpoint = loopback(free_port())
    stop = threading.Event()
    with open_session(ZenohConfig(listen=[endpoint])):
        thread = threading.Thread(
            target=run_driver, name=name, daemon=True,
            args=(component, ZenohConfig(connect=[endpoint]), Keys("fuzz"), name),
            kwargs={"stop": stop, "retry_s": 0.2},
        )  # fmt: skip
        thread.start()
        try:
            yield thread
        finally:
            stop.set()
            thread.join(timeout=10)


def can_frames(count: int, seed: int = 11) -> dict[str, Any]:
    """``count`` random frames into a can-base node beside the ODrive emulator."""
    rng = np.random.default_rng(seed)
    channel = f"fuzz-{uuid.uuid4().hex}"
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    odrive = OdrivePair(emulator_bus, (0, 1))
    stop = threading.Event()

    def emulate() -> None:
        while not stop.is_set():
            odrive.drain()
            odrive.advance(time.monotonic())
            stop.wait(0.001)

    driver = CanBaseDriver(CanBaseConfig(bus=CanBusConfig(interface="virtual", channel=channel)),
                           Keys("fuzz"))  # fmt: skip
    emulator = threading.Thread(target=emulate, name="odrive", daemon=True)
    injector = can.Bus(interface="virtual", channel=channel)
    kinds: dict[str, int] = {}
    try:
        with Crashes() as crashes, driver_node(driver, "can-base") as node:
            emulator.start()
            ready = _until(lambda: driver.base is not None and driver.base.stats.frames_in > 50,
                           START_S)  # fmt: skip
            base = driver.base
            if not ready or base is None:
                raise RuntimeError("the can-base node never heard the emulator")
            before = dict(vars(base.stats))
            started = time.monotonic()
            for index in range(count):
                kind, frame = _random_frame(rng)
                kinds[kind] = kinds.get(kind, 0) + 1
                injector.send(frame)
                if index % 500 == 499:  # let the receive thread keep up
                    _until(functools.partial(_caught_up, driver, base, before["frames_in"] + index),
                           10.0)  # fmt: skip
            seconds = time.monotonic() - started
            stats = base.stats
            _drained(lambda: stats.frames_in)
            after = dict(vars(stats))
            alive = node.is_alive() and driver.base is base
            found = list(crashes.found)
    finally:
        stop.set()
        emulator.join(timeout=5)
        injector.shutdown()
        emulator_bus.shutdown()
    counters = {name: after[name] - before[name] for name in after}
    return {"frames": count, "kinds": kinds, "seconds": seconds, "crashes": len(found) +
            (not alive), "crash_messages": found[:5], "driver_counters": counters}  # fmt: skip


def _caught_up(driver: CanBaseDriver, base: CanBase, frames: float) -> bool:
    """The driver handled ``frames`` (or a crash replaced its base: stop waiting)."""
    return driver.base is not base or base.stats.frames_in >= 0.9 * frames


def _drained(count: Callable[[], int]) -> None:
    """Wait (up to 10 s) until ``count`` grows by less than the emulator's own frames
    (about 220/s) over 0.2 s: the fuzz frames queued on the bus are all handled."""
    for _ in range(50):
        before = count()
        time.sleep(0.2)  # a rate over a window: there is no event to wait on
        if count() - before < 100:
            return


def _random_frame(rng: np.random.Generator) -> tuple[str, can.Message]:
    """One random frame and its kind; never a command to the emulated axes (nodes 0, 1)."""
    roll = rng.random()
    data = rng.bytes(int(rng.integers(0, 9)))
    if roll < 0.3:  # our axes' telemetry with random payloads (NaN and infinities included)
        cmd = Cmd.HEARTBEAT if rng.random() < 0.5 else Cmd.GET_ENCODER_ESTIMATES
        if rng.random() < 0.3:
            value = [math.nan, math.inf, -math.inf, 1e38][int(rng.integers(4))]
            data = struct.pack("<ff", value, float(rng.normal()))
        ident = arbitration_id(int(rng.integers(2)), cmd)
        return "our telemetry", can.Message(arbitration_id=ident, is_extended_id=False, data=data)
    if roll < 0.4:
        ident = int(rng.integers(1 << 11))
        return "remote", can.Message(arbitration_id=ident, is_extended_id=False,
                                     is_remote_frame=True, dlc=int(rng.integers(9)))  # fmt: skip
    if roll < 0.5:
        return "error", can.Message(is_error_frame=True, data=data)
    if roll < 0.6:
        ident = int(rng.integers(1 << 29))
        return "extended", can.Message(arbitration_id=ident, is_extended_id=True, data=data)
    node = int(rng.integers(2, 64))  # other nodes, any command
    ident = node << 5 | int(rng.integers(32))
    return "other nodes", can.Message(arbitration_id=ident, is_extended_id=False, data=data)


def mavlink_bytes(total: int, seed: int = 13) -> dict[str, Any]:
    """``total`` bytes of noise and odd MAVLink into a sonar node, between good scans."""
    rng = np.random.default_rng(seed)
    config = SonarDriverConfig()
    ring = SonarRingPty(config.geometry())
    driver = SonarDriver(SonarDriverConfig(port=ring.path), Keys("fuzz"))
    good = SonarScan(ranges=[1.5] * N_SONARS, ages=[0.0] * N_SONARS, valid=[True] * N_SONARS,
                     max_range=5.0, stamp=0.0)  # fmt: skip
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=196)
    kinds: dict[str, int] = {}
    try:
        with Crashes() as crashes, driver_node(driver, "sonar") as node:
            if not _until(lambda: _scans(driver) > 0, START_S, lambda: ring.send_scan(good, 0)):
                raise RuntimeError("the sonar node never read the ring")
            reader = driver.reader
            started, written = time.monotonic(), 0
            while written < total:
                kind, chunk = _random_mavlink(rng, mav)
                kinds[kind] = kinds.get(kind, 0) + len(chunk)
                _write_all(ring, chunk)
                written += len(chunk)
                if rng.random() < 0.05:
                    ring.send_scan(good, 0)
            seconds = time.monotonic() - started
            scans = _scans(driver)
            recovered = _until(lambda: _scans(driver) > scans + 3, 10.0,
                               lambda: ring.send_scan(good, 0))  # fmt: skip
            alive = node.is_alive() and driver.reader is reader
            stats = dict(driver.reader.stats.__dict__) if driver.reader else {}
            found = list(crashes.found)
    finally:
        ring.close()
    return {"bytes": written, "kinds_bytes": kinds, "seconds": seconds,
            "crashes": len(found) + (not alive), "crash_messages": found[:5],
            "scans_after": recovered, "driver_counters": stats}  # fmt: skip


def _scans(driver: SonarDriver) -> int:
    return driver.reader.stats.scans if driver.reader is not None else 0


def _write_all(ring: SonarRingPty, data: bytes) -> None:
    """Write ``data`` in pieces the emulator's line takes whole (it drops a piece that does
    not fit the backlog: wait for the driver to read, then write it again)."""
    for start in range(0, len(data), 1024):
        piece = data[start : start + 1024]
        while True:
            dropped = ring.dropped_writes
            ring.write_raw(piece)
            if ring.dropped_writes == dropped:
                break
            time.sleep(0.002)  # the driver reads the line within its 20 ms poll


def _random_mavlink(rng: np.random.Generator, mav: Any) -> tuple[str, bytes]:
    """A piece of line noise or odd MAVLink 2, and its kind."""
    roll = rng.random()
    if roll < 0.25:
        return "random bytes", rng.bytes(int(rng.integers(1, 512)))
    if roll < 0.4:  # start markers among the noise: the parser must resynchronise
        noise = bytearray(rng.bytes(int(rng.integers(8, 256))))
        for index in rng.integers(0, len(noise), 4):
            noise[index] = 0xFD
        return "noise with start markers", bytes(noise)
    if roll < 0.75:  # well-framed, correct CRC, random payload of a random known message
        msgid = int(rng.choice(list(mavlink.mavlink_map)))
        kind = mavlink.mavlink_map[msgid]
        return "random payload, good CRC", _frame(msgid, rng.bytes(int(rng.integers(1, 256))),
                                                  kind.crc_extra)  # fmt: skip
    if roll < 0.9:  # our messages with random field values (ids, distances, NaN angles)
        if rng.random() < 0.5:
            message = mav.distance_sensor_encode(
                int(rng.integers(1 << 32)), *(int(v) for v in rng.integers(0, 1 << 16, 3)),
                int(rng.integers(256)), int(rng.integers(256)), int(rng.integers(256)),
                int(rng.integers(256)),
            )  # fmt: skip
        else:
            odd = [math.nan, math.inf, -math.inf, 0.0, -5.0, 1e30]
            message = mav.obstacle_distance_encode(
                int(rng.integers(1 << 62)), 0, [int(v) for v in rng.integers(0, 1 << 16, 72)],
                int(rng.integers(256)), int(rng.integers(1 << 16)), int(rng.integers(1 << 16)),
                odd[int(rng.integers(len(odd)))], odd[int(rng.integers(len(odd)))],
                int(rng.integers(256)),
            )  # fmt: skip
        return "our messages, odd values", bytes(message.pack(mav))
    frame = bytearray(mav.distance_sensor_encode(0, 10, 500, 42, 1, 3, 0, 255).pack(mav))
    if rng.random() < 0.5:
        frame[int(rng.integers(len(frame)))] ^= 0xFF  # bad CRC or a broken header
        return "corrupted frames", bytes(frame)
    return "truncated frames", bytes(frame[: int(rng.integers(1, len(frame)))])


def _frame(msgid: int, payload: bytes, crc_extra: int) -> bytes:
    """A MAVLink 2 frame with a correct checksum around any payload."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 196,
                         msgid & 0xFFFF, msgid >> 16)  # fmt: skip
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", crc_extra))
    return header + payload + struct.pack("<H", crc.crc)


def _until(condition: Callable[[], bool], timeout: float,
           feed: Callable[[], None] = lambda: None) -> bool:  # fmt: skip
    """Feed and poll ``condition`` (state of in-process threads) until true or ``timeout``."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        feed()
        time.sleep(0.01)
    return True


# -- the run -------------------------------------------------------------------------------


def run_node_faults(out_dir: Path, quick: bool) -> dict[str, Any]:
    """Every section; written to ``out_dir/fault_nodes.json`` as they finish."""
    plan = QUICK if quick else FULL
    out_dir.mkdir(parents=True, exist_ok=True)
    out_dir = out_dir.resolve()
    results: dict[str, Any] = {"quick": quick, "plan": dataclasses.asdict(plan)}
    sections: list[tuple[str, Callable[[], dict[str, Any]]]] = [
        ("sim", lambda: sim_faults(out_dir, plan)),
        ("unplug", lambda: {"unplug": unplugging(out_dir, plan)}),
        ("can_frames", lambda: {"can_frames": can_frames(plan.can_frames)}),
        ("mavlink_bytes", lambda: {"mavlink_bytes": mavlink_bytes(plan.mavlink_bytes)}),
    ]
    if plan.hil:
        sections.insert(1, ("hil", lambda: hil_faults(out_dir, plan)))
    for name, run in sections:
        print(f"fault-nodes: {name} ...", flush=True)
        started = time.monotonic()
        for key, value in run().items():  # pause and kill lists of both set-ups add up
            if isinstance(value, list):
                results.setdefault(key, []).extend(value)
            elif isinstance(value, dict) and key in results:
                results[key].update(value)
            else:
                results[key] = value
        results.setdefault("section_seconds", {})[name] = round(time.monotonic() - started, 1)
        (out_dir / "fault_nodes.json").write_text(json.dumps(results, indent=2) + "\n")
    results["crashes"] = crash_count(results)
    (out_dir / "fault_nodes.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


def crash_count(results: dict[str, Any]) -> int:
    """Every crash in ``results``: node processes that died (each once), and the driver
    nodes' crashes under random CAN frames and MAVLink bytes."""
    died = {f"{entry.get('setup', 'devices')}:{name}"
            for part in ("pause", "kill", "unplug") for entry in results.get(part, [])
            for name in entry["died"]}  # fmt: skip
    died |= {f"sim:{name}" for name in results.get("garbage", {}).get("died", [])}
    return len(died) + sum(results.get(part, {}).get("crashes", 0)
                           for part in ("can_frames", "mavlink_bytes"))  # fmt: skip


def _s(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _rows(title: str, header: list[tuple[str, int]], rows: list[list[object]]) -> list[str]:
    """A titled table: ``header`` names and widths (negative: left-aligned)."""
    def line(cells: list[object]) -> str:
        return " ".join(f"{cell!s:<{-w}}" if w < 0 else f"{cell!s:>{w}}"
                        for cell, (_, w) in zip(cells, header, strict=True))  # fmt: skip

    return ["", title, line([name for name, _ in header]), *(line(row) for row in rows)]


def table(results: dict[str, Any]) -> str:
    """The results as readable tables."""
    def learns(e: dict[str, Any]) -> str:
        if not e["rearm_needed"]:
            return _s(e["learning_after_s"])
        return f"rearm+{_s(e['learning_after_rearm_s'])}"

    lines = _rows(
        "SIGSTOP, then SIGCONT (paused: s from SIGSTOP; moved, turned: m and rad the true "
        "robot went while stopped, still: s until its position stood still; commands, learns: "
        "s from SIGCONT, rearm+: after an e-stop release)",
        [("setup", -5), ("node", -10), ("stopped", 7), ("paused", 6), ("moved", 6),
         ("turned", 6), ("still", 5), ("commands", 8), ("learns", 10), ("died", 4),
         ("why paused", -1)],
        [[e["setup"], e["node"], _s(e["stopped_s"]), _s(e["controller_paused_after_s"]),
          _s(e["moved_m"]), _s(e["turned_rad"]), _s(e["still_after_s"]),
          _s(e["commanding_after_s"]), learns(e), len(e["died"]), e["pause_reason"]]
         for e in results.get("pause", [])],
    )  # fmt: skip
    lines += _rows(
        "SIGKILL, restarted once the controller paused (paused: s from the kill; commands, "
        "learns: s from the restart)",
        [("setup", -5), ("node", -10), ("paused", 6), ("commands", 8), ("learns", 10),
         ("died", 4)],
        [[e["setup"], e["node"], _s(e["controller_paused_after_s"]),
          _s(e["commanding_after_s"]), learns(e), len(e["died"])]
         for e in results.get("kill", [])],
    )  # fmt: skip
    rearms = results.get("spontaneous_rearms", {})
    if rearms:
        lines += ["", "re-arms needed with no fault injected (a heartbeat late under load): "
                  + ", ".join(f"{setup} {count}" for setup, count in rearms.items())]
    for name, state in results.get("driver_status", {}).items():
        lines.append(f"  {name} at the end: {state}")
    lines += _rows(
        "unplugged, replugged under a new node (s from the replug until data flows)",
        [("device", -9), ("replugs", 7), ("recovered", 9), ("p50", 6), ("max", 6),
         ("died", 4), ("nodes", -1)],
        [[e["device"], e["replugs"], e["recovered"],
          _s((e["replug_to_data_s"] or {}).get("p50_s")),
          _s((e["replug_to_data_s"] or {}).get("max_s")), len(e["died"]),
          " -> ".join(e["nodes"])] for e in results.get("unplug", [])],
    )  # fmt: skip
    part = results.get("garbage")
    if part:
        lines += _rows(
            f"malformed samples ({part['seconds']:.0f} s; learning steps meanwhile "
            f"{part['learning_steps_meanwhile']}; died {len(part['died'])})",
            [("key", -28), ("node", -10), ("sent", 7), ("dropped", 8)],
            [[key, e["node"], e["sent"], e["dropped"]] for key, e in part["per_key"].items()],
        )  # fmt: skip
    for name, unit in (("can_frames", "frames"), ("mavlink_bytes", "bytes")):
        part = results.get(name)
        if part:
            counters = ", ".join(f"{k} {v}" for k, v in part["driver_counters"].items() if v)
            lines += ["", f"{name}: {part[unit]} {unit} in {part['seconds']:.1f} s, "
                      f"crashes {part['crashes']}", f"  driver counters: {counters}"]  # fmt: skip
    lines += ["", f"crashes in all: {results.get('crashes', 0)}"]
    return "\n".join(lines[1:])


def main(argv: list[str]) -> int:
    """``sspql bench fault-nodes --out DIR [--quick]``."""
    parser = argparse.ArgumentParser(prog="sspql bench fault-nodes",
                                     description=__doc__.split("\n")[0])  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="results directory")
    parser.add_argument("--quick", action="store_true", help="a brief run of every part")
    args = parser.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} is not a directory")
    (args.out / "logs").mkdir(parents=True, exist_ok=True)
    logging.basicConfig(filename=args.out / "logs" / "in-process.log", level=logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip
    try:
        results = run_node_faults(args.out, args.quick)
    except RuntimeError as error:  # a set-up that never came up: the logs say why
        print(f"sspql bench fault-nodes: {error}; the parts done are in "
              f"{args.out / 'fault_nodes.json'}", file=sys.stderr)  # fmt: skip
        return 1
    print(table(results))
    print(f"written to {args.out / 'fault_nodes.json'}")
    return 0 if results["crashes"] == 0 else 1
