"""``sspql bench latency --out DIR``: Zenoh round trip and control-loop latency on loopback.

Measured in one run, each between two processes on 127.0.0.1, in ``--blocks`` alternating
blocks (raw and relayed round trips, a control-loop run, a plumbing-floor run), so the figures
see the same spells of machine load: on two shared cores the tails (p99) follow the load, and
a ratio of p99s taken minutes apart says more about the machine than about the loop. The
figures pool every block; each block's own figures and ratios are reported too.

- ``zenoh_rtt_us``: the raw round trip. This process publishes a payload as large as one
  tick's sensor samples on ``bench/ping``; an echo process (``python -m bench.latency echo``)
  answers from its Zenoh callback with a payload as large as a ``cmd_vel``. The time is from
  ``put`` to the answer arriving in this process's main thread through the same kind of
  inbox every node receives through.
- ``codec_relay_us``: what the codec adds to the round trip: the same round trip, but this
  process encodes a real :class:`~interfaces.messages.SimFrame` and a relay process
  (``python -m bench.latency relay``) takes it from a Zenoh channel in its main thread (one
  hand-over, as the echo's callback), decodes and validates it with the codec, and answers an
  encoded ``CmdVel``, which this process takes from its inbox and decodes: the raw round trip
  plus the codec both ways, no node, base or controller logic.
- ``loop_latency_us``: the control loop. Fresh ``sspql sim-base`` and ``sspql controller``
  processes run one lockstep episode per block; the base times each tick from its first
  sample leaving (before it is encoded) to the controller's command for that tick arriving
  and being decoded (perception, task and learner included; ticks the base had to resend are
  left out).
- ``ticks_per_s``: lockstep ticks per second of those runs.
- ``plumbing_floor_us``: the same lockstep base answered by a stand-in controller
  (``python -m bench.latency zero``) that sends zero velocity at once through the inbox,
  codec and publisher every node uses: the loop's latency without perception, task or
  learner, i.e. what the target leaves for the controller's work
  (``floor_p99_over_rtt_p99``).
- ``controller_compute_us``: the part of the loop spent in the controller, from a tick's
  last sample leaving its inbox to the command being sent (task, perception, learner).

- ``realtime``: the controller as the robot runs it (``config/robot.toml``: real time, the
  learners journaled on disk with fsync, Rerun recording to a file, SSPQL's replans as
  configured) against ``sspql sim-base`` in real time with odometry at the drivers' rate
  (``sspql can-base``'s), ``--realtime-s`` seconds per block: ``sample_to_command_us`` from
  an odometry sample leaving the base to the first command for it arriving (p50, p99, max;
  the learning step runs after that command: :mod:`controller.answer_first`), and
  ``plumbing_floor_us``, the same base answered at once by a stand-in subscribed to what the
  controller subscribes to (``python -m bench.latency zero-realtime``). Targets: p99 at most
  1.2x the floor's, max under 10 ms, and no gap between commands as long as the deadman's
  (``max_command_gap_ms``).

The first :data:`WARMUP` round trips and ticks of each block are not timed (the first
:data:`REALTIME_WARMUP` samples of a real-time run). Target: loop p99
at most twice the raw round trip's p99 (``target_met``, pooled). Written to
``DIR/latency.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import queue
import sys
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from controller.config import Wiring, sensor_subscriptions
from controller.results import ControllerResult
from controller.runlog import RUNLOG_FILE
from drivers.can_base import CanBaseConfig
from interfaces.codec import decode, encode
from interfaces.keys import Keys
from interfaces.messages import BlobList, CmdVel, Odometry, SimFrame, SimTruth, SonarScan
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.node import Received, open_node
from runtime.options import refuse, writable_dir
from runtime.processes import free_port
from runtime.recording.parts import RunRecording
from sim.base_node import SimBaseConfig, SimBaseResult
from sim.launch import (
    Child,
    SimRunConfig,
    json_text,
    node_args,
    percentiles_us,
    read_records,
    read_result,
    result_path,
    running,
)

PING = f"{Keys('bench').root}/ping"
PONG = f"{Keys('bench').root}/pong"
RELAY_PING = f"{Keys('bench').root}/relay/frame"
RELAY_PONG = f"{Keys('bench').root}/relay/cmd"
CHANNEL_SIZE = 16
WARMUP = 200
"""Round trips, and lockstep ticks, discarded before timing (routes, caches, first
allocations, publisher declarations)."""

RUN_TIMEOUT_S = 600.0
"""Longest a block's control-loop or floor run may take."""

TARGET_RATIO = 2.0
"""The target: loop p99 at most this many times the raw round trip's p99."""


def sample_frame() -> SimFrame:
    """A lockstep frame as the base sends it (16 sonar ranges, no blobs)."""
    return SimFrame(
        tick=1,
        odom=Odometry(x=1.0, y=1.0, theta=0.1, linear=0.1, angular=0.1, stamp=1.0, tick=1),
        sonar=SonarScan(ranges=[2.5] * 16, ages=[0.0] * 16, valid=[True] * 16, max_range=5.0,
                        stamp=1.0, tick=1),
        blobs=BlobList(blobs=[], stamp=1.0, tick=1),
        truth=SimTruth(episode=0, tick=1, box_in_goal=False, robot_x=1.0, robot_y=1.0,
                       robot_theta=0.1, box_x=2.0, box_y=2.0, box_theta=0.0, stamp=1.0),
    )


def tick_payload_sizes() -> tuple[int, int]:
    """Bytes one lockstep tick sends each way: the base's frame, the controller's command."""
    command = CmdVel(linear=0.1, angular=0.1, tick=1, stamp=1.0)
    return len(encode(sample_frame())), len(encode(command))


def wait_for_exit(child: Child, beside: Child, what: str) -> None:
    """Wait (up to :data:`RUN_TIMEOUT_S`) for ``child`` to exit 0 while ``beside``, the node
    it runs against, stays up; RuntimeError naming ``what`` otherwise."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while child.exited() is None:
        if time.monotonic() > deadline or beside.exited() is not None:
            raise RuntimeError(f"{what} failed:\n{child.tail()}\n{beside.tail()}")
        time.sleep(0.1)  # polling a child process: nothing to block on
    if child.exited() != 0:
        raise RuntimeError(f"{what} failed:\n{child.tail()}")


def echo(endpoint: str, reply_size: int, low_latency: bool) -> int:
    """The echo process: answer every ping from the callback; stops when stdin closes."""
    with open_session(ZenohConfig(connect=[endpoint], low_latency=low_latency)) as session:
        reply = b"r" * reply_size
        publisher = session.declare_publisher(PONG, express=True)
        session.declare_subscriber(PING, lambda _sample: publisher.put(reply))
        print("ready", flush=True)
        sys.stdin.read()  # the parent closes our stdin to stop us
    return 0


def relay(endpoint: str, low_latency: bool) -> int:
    """The relay process: each frame from a channel, decoded, answered with its command, all
    in the main thread; runs until SIGTERM (no handler: the default ends it at once)."""
    with open_session(ZenohConfig(connect=[endpoint], low_latency=low_latency)) as session:
        publisher = session.declare_publisher(RELAY_PONG, express=True)
        frames = session.declare_subscriber(RELAY_PING, zenoh.handlers.FifoChannel(CHANNEL_SIZE))
        print("ready", flush=True)
        for sample in frames.handler:
            frame = decode(sample.payload.to_bytes(), SimFrame)
            publisher.put(encode(CmdVel(0.0, 0.0, tick=frame.tick, stamp=frame.odom.stamp)))
    return 0


class Echo:
    """This process's end of the round trips: a session with an inbox for each, an echo
    process answering ``ping`` from its Zenoh callback and a relay process answering frames
    (:func:`relay`). Open for the whole bench (idle between blocks), so every block times the
    same routes."""

    def __init__(self, payload_size: int, reply_size: int, out: Path, *, low_latency: bool):
        self.payload = b"p" * payload_size
        self.reply_size = reply_size
        self.out = out
        self.low_latency = low_latency

    def __enter__(self) -> Echo:
        self._stack = contextlib.ExitStack()
        try:
            self._open()
        except BaseException:
            self._stack.close()  # the echo process stopped, the session closed
            raise
        return self

    def _open(self) -> None:
        endpoint = loopback(free_port())
        session = self._stack.enter_context(
            open_session(ZenohConfig(listen=[endpoint], low_latency=self.low_latency))
        )
        self.inbox, self.publisher = self._route(session, PING, PONG)
        self.relay_inbox, self.relay_publisher = self._route(session, RELAY_PING, RELAY_PONG)
        flag = str(int(self.low_latency))
        echo = Child("echo", ["bench", "latency", "echo", endpoint, str(self.reply_size), flag],
                     self.out / "echo.log", stdin=True)
        self._stack.callback(echo.stop)
        relay = Child("relay", ["bench", "latency", "relay", endpoint, flag],
                      self.out / "relay.log")
        self._stack.callback(relay.stop)
        self._await(echo, self.publisher, self.payload, self.inbox)
        self._await(relay, self.relay_publisher, encode(sample_frame()), self.relay_inbox)

    @staticmethod
    def _route(
        session: zenoh.Session, out_key: str, back_key: str
    ) -> tuple[queue.SimpleQueue[zenoh.Sample], zenoh.Publisher]:
        """An inbox of what comes back on ``back_key`` (as a node's) and a publisher on
        ``out_key``."""
        inbox: queue.SimpleQueue[zenoh.Sample] = queue.SimpleQueue()
        session.declare_subscriber(back_key, lambda sample: inbox.put_nowait(sample))
        return inbox, session.declare_publisher(out_key, express=True)

    @staticmethod
    def _await(
        child: Child, publisher: zenoh.Publisher, payload: bytes,
        inbox: queue.SimpleQueue[zenoh.Sample],
    ) -> None:
        """Send ``payload`` until ``child`` answers (its route exists); RuntimeError if it
        does not within 30 s or exits."""
        deadline = time.monotonic() + 30.0
        while True:
            publisher.put(payload)
            try:
                inbox.get(timeout=0.1)
                break
            except queue.Empty:
                if time.monotonic() > deadline or child.exited() is not None:
                    raise RuntimeError(f"no {child.name}:\n{child.tail()}") from None
        while not inbox.empty():  # answers to pings sent before the route settled
            inbox.get_nowait()

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def round_trips(self, rounds: int) -> list[float]:
        """Times (s) of ``rounds`` pings, after :data:`WARMUP` untimed ones."""

        def ping(_round: int) -> None:
            self.publisher.put(self.payload)
            self.inbox.get(timeout=5.0)

        return _timed(rounds, ping)

    def relay_round_trips(self, rounds: int) -> list[float]:
        """Times (s) of ``rounds`` frames through the relay process (see ``codec_relay_us``),
        after :data:`WARMUP` untimed ones."""
        frame = sample_frame()

        def relayed(round_: int) -> None:
            tick = frame.tick + 1 + round_  # an answer to a route-finding frame is older
            self.relay_publisher.put(encode(msgspec.structs.replace(frame, tick=tick)))
            while decode(self.relay_inbox.get(timeout=5.0).payload.to_bytes(), CmdVel).tick < tick:
                pass

        return _timed(rounds, relayed)


def _timed(rounds: int, round_trip: Callable[[int], None]) -> list[float]:
    """Times (s) of ``round_trip(i)`` for the ``rounds`` rounds after :data:`WARMUP` untimed."""
    times = []
    for i in range(WARMUP + rounds):
        start = time.perf_counter()
        round_trip(i)
        if i >= WARMUP:
            times.append(time.perf_counter() - start)
    return times


def control_loop(
    ticks: int, seed: int, scenario: str, out: Path, *, low_latency: bool
) -> tuple[SimBaseResult, ControllerResult]:
    """One lockstep episode of ``ticks`` ticks from ``scenario`` between two fresh node
    processes (their logs and results in ``out``)."""
    config = SimRunConfig(
        out=str(out),
        episodes=1,
        seed=seed,
        scenarios=scenario,
        max_episode_ticks=ticks,
        rerun="off",
        low_latency=low_latency,
        log_level="WARNING",
    )
    out.mkdir(parents=True, exist_ok=True)
    records = out / "episodes.jsonl"
    for stale in (records, result_path(out, "controller"), result_path(out, "sim-base")):
        stale.unlink(missing_ok=True)
    with running(config, out, RunRecording("off", out)) as children:
        wait_for_exit(children["controller"], children["sim-base"], "the control loop run")
    base = read_result(result_path(out, "sim-base"), SimBaseResult)
    result = read_result(result_path(out, "controller"), ControllerResult)
    if base is None or result is None or not read_records(records):
        raise RuntimeError("a node wrote no result")
    return base, result


def answer_zero(endpoint: str, ticks: int, low_latency: bool) -> int:
    """The stand-in controller of :func:`plumbing_floor`: a node that answers each lockstep
    frame with zero velocity at once, through the inbox, codec and publisher every node uses;
    exits once it answered ``ticks`` ticks."""
    keys = Keys()
    config = ZenohConfig(connect=[endpoint], low_latency=low_latency)
    with open_node(config, keys, "controller") as node:
        node.subscribe(keys.sim_frame, SimFrame)
        answered: set[int] = set()
        while not node.stopping and len(answered) < ticks:
            event = node.next_event(0.05)
            if isinstance(event, Received) and isinstance(event.message, SimFrame):
                frame = event.message
                command = CmdVel(0.0, 0.0, tick=frame.tick, stamp=frame.odom.stamp)
                node.publish(keys.cmd_vel, command)
                answered.add(frame.tick)
    return 0


def plumbing_floor(ticks: int, seed: int, out: Path, *, low_latency: bool) -> list[float]:
    """Loop latencies (s) of ``ticks`` lockstep ticks of ``sspql sim-base`` answered by
    :func:`answer_zero` instead of the controller: what the nodes' plumbing alone costs (the
    hand-over to the loop, decoding, encoding), with no perception, task or learner."""
    config = SimRunConfig(
        out=str(out), seed=seed, rerun="off", low_latency=low_latency, log_level="WARNING"
    )
    out.mkdir(parents=True, exist_ok=True)
    result = result_path(out, "sim-base")
    result.unlink(missing_ok=True)
    endpoint = loopback(free_port())
    base_args = node_args(config, endpoint, out, RunRecording("off", out))["sim-base"]
    base = Child("sim-base", base_args, out / "sim-base.log")
    try:
        zero_args = ["bench", "latency", "zero", endpoint, str(ticks), str(int(low_latency))]
        answering = Child("zero", zero_args, out / "zero.log")
        try:
            wait_for_exit(answering, base, "the plumbing floor run")
        finally:
            answering.stop()
    finally:
        base.stop()
    measured = read_result(result, SimBaseResult)
    if measured is None:
        raise RuntimeError(f"the base wrote no result:\n{base.tail()}")
    return measured.loop_latency_s[WARMUP:]


REALTIME_WARMUP = 20
"""Samples of each real-time run not timed (a second at the drivers' odometry rate)."""

REALTIME_TARGET_RATIO = 1.2
"""Real-time target: sample-to-command p99 at most this many times the floor's p99 ..."""

REALTIME_TARGET_MAX_S = 0.010
"""... and no sample's command later than this (s) after it."""


def odometry_period_s() -> float:
    """The period (s) of the odometry the robot's base driver publishes (``sspql can-base``'s
    default rate): the real-time runs' tick."""
    return 1.0 / CanBaseConfig().odometry_rate


def realtime_base(config: SimRunConfig, endpoint: str, out: Path) -> Child:
    """``sspql sim-base`` in real time at the drivers' odometry rate, listening on
    ``endpoint`` (its log and result in ``out``)."""
    args = node_args(config, endpoint, out, RunRecording("off", out))["sim-base"]
    return Child("sim-base", [*args, "--dt", repr(odometry_period_s())], out / "sim-base.log")


def run_for(seconds: float, child: Child, beside: Child, started: Path) -> None:
    """Let ``child`` and ``beside`` run ``seconds`` once ``started`` has bytes (the child is
    past its start-up); RuntimeError if either exits or it does not start within
    :data:`RUN_TIMEOUT_S`."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    end = math.inf
    while (now := time.monotonic()) < end:
        if child.exited() is not None or beside.exited() is not None or now > deadline:
            raise RuntimeError(f"the real-time run failed:\n{child.tail()}\n{beside.tail()}")
        if end == math.inf and started.exists() and started.stat().st_size > 0:
            end = now + seconds
        time.sleep(0.1)  # polling child processes and a file: nothing to block on


def realtime_loop(
    seconds: float, seed: int, out: Path, *, low_latency: bool
) -> tuple[SimBaseResult, ControllerResult]:
    """``seconds`` of the controller as ``config/robot.toml`` runs it (real time, learners
    journaled on disk with fsync in ``out/state``, Rerun recording to a file, SSPQL replanning
    as configured) against the base in real time at the drivers' odometry rate."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in (result_path(out, "controller"), result_path(out, "sim-base")):
        stale.unlink(missing_ok=True)
    config = SimRunConfig(
        out=str(out), state_dir=str(out / "state"), episodes=1000, seed=seed, mode="realtime",
        rerun="file", low_latency=low_latency, log_level="WARNING",
    )
    endpoint = loopback(free_port())
    recording = RunRecording("file", out)
    base = realtime_base(config, endpoint, out)
    try:
        controller_args = node_args(config, endpoint, out, recording)["controller"]
        controller = Child("controller", controller_args, out / "controller.log")
        try:  # the run log gets its first bytes about a second into the first episode
            run_for(seconds, controller, base, out / RUNLOG_FILE)
        finally:
            controller.stop()
    finally:
        base.stop()
    measured = read_result(result_path(out, "sim-base"), SimBaseResult)
    result = read_result(result_path(out, "controller"), ControllerResult)
    if measured is None or result is None:
        raise RuntimeError(f"a real-time node wrote no result:\n{base.tail()}")
    return measured, result


def answer_zero_realtime(endpoint: str, low_latency: bool) -> int:
    """The stand-in controller of :func:`realtime_floor`: subscribed to what a real-time
    controller subscribes to, it answers each odometry sample with zero velocity at once,
    until SIGTERM (it prints a line once subscribed)."""
    keys = Keys()
    config = ZenohConfig(connect=[endpoint], low_latency=low_latency)
    with open_node(config, keys, "controller") as node:
        for key, kind in sensor_subscriptions(Wiring(mode="realtime"), keys):
            node.subscribe(key, kind)
        print("answering", flush=True)
        while not node.stopping:
            event = node.next_event(0.05)
            if isinstance(event, Received) and isinstance(event.message, Odometry):
                odom = event.message
                node.publish(keys.cmd_vel, CmdVel(0.0, 0.0, tick=odom.tick, stamp=odom.stamp))
    return 0


def realtime_floor(seconds: float, seed: int, out: Path, *, low_latency: bool) -> list[float]:
    """Sample-to-command times (s) of ``seconds`` of the real-time base answered by
    :func:`answer_zero_realtime`: the plumbing alone, at the same rate."""
    out.mkdir(parents=True, exist_ok=True)
    result_path(out, "sim-base").unlink(missing_ok=True)
    config = SimRunConfig(out=str(out), seed=seed, mode="realtime", rerun="off",
                          low_latency=low_latency, log_level="WARNING")
    endpoint = loopback(free_port())
    base = realtime_base(config, endpoint, out)
    try:
        zero_args = ["bench", "latency", "zero-realtime", endpoint, str(int(low_latency))]
        answering = Child("zero", zero_args, out / "zero.log")
        try:
            run_for(seconds, answering, base, out / "zero.log")
        finally:
            answering.stop()
    finally:
        base.stop()
    measured = read_result(result_path(out, "sim-base"), SimBaseResult)
    if measured is None:
        raise RuntimeError(f"the base wrote no result:\n{base.tail()}")
    return measured.loop_latency_s[REALTIME_WARMUP:]


class Block(msgspec.Struct):
    """One block of the bench: round trips (raw, then through the relay), then a control loop
    run, then the plumbing floor, right after one another."""

    zenoh_rtt_us: dict[str, float]
    codec_relay_us: dict[str, float]
    loop_latency_us: dict[str, float]
    plumbing_floor_us: dict[str, float]
    controller_compute_us: dict[str, float]
    ticks_per_s: float
    loop_p99_over_rtt_p99: float
    floor_p99_over_rtt_p99: float
    relay_p99_over_rtt_p99: float
    realtime_sample_to_command_us: dict[str, float]
    realtime_floor_us: dict[str, float]


def run_latency(
    out: Path, *, rounds: int, ticks: int, blocks: int, seed: int, low_latency: bool = False,
    realtime_s: float = 20.0,
) -> dict[str, object]:
    """Measure both in ``blocks`` alternating blocks and write ``out/latency.json``; returns
    what it wrote. Each block times ``rounds // blocks`` round trips, then ``ticks // blocks``
    lockstep ticks (seed ``seed + block``, scenarios a and b in turn), then ``realtime_s``
    seconds of the real-time controller and as long of its plumbing floor, so all figures see
    the same spells of machine load; the reported figures pool every block."""
    if blocks < 1 or ticks // blocks <= WARMUP or rounds // blocks < 1:
        raise ValueError(
            f"need blocks >= 1, ticks per block > {WARMUP} and a round per block, got "
            f"{blocks} blocks of {ticks // max(blocks, 1)} ticks and {rounds // max(blocks, 1)}"
            " rounds"
        )
    if not realtime_s * CanBaseConfig().odometry_rate > REALTIME_WARMUP:
        raise ValueError(f"need real-time runs longer than their {REALTIME_WARMUP} untimed "
                         f"samples, got {realtime_s} s")
    out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    sent, answered = tick_payload_sizes()
    rtt: list[float] = []
    relayed: list[float] = []
    loop: list[float] = []
    floor: list[float] = []
    compute: list[float] = []
    realtime: list[float] = []
    realtime_floor_s: list[float] = []
    command_gap = 0.0
    done: list[Block] = []
    ticks_run, loop_wall = 0, 0.0
    with Echo(sent, answered, out, low_latency=low_latency) as echo:
        for block in range(blocks):
            block_rtt = echo.round_trips(rounds // blocks)
            block_relayed = echo.relay_round_trips(rounds // blocks)
            base, controller = control_loop(
                ticks // blocks, seed + block, "ab"[block % 2], out / f"block-{block}",
                low_latency=low_latency,
            )
            block_floor = plumbing_floor(
                ticks // blocks, seed + block, out / f"block-{block}" / "floor",
                low_latency=low_latency,
            )
            rt_base, _ = realtime_loop(
                realtime_s, seed + block, out / f"block-{block}" / "realtime",
                low_latency=low_latency,
            )
            block_realtime = rt_base.loop_latency_s[REALTIME_WARMUP:]
            block_rt_floor = realtime_floor(
                realtime_s, seed + block, out / f"block-{block}" / "realtime-floor",
                low_latency=low_latency,
            )
            command_gap = max(command_gap, rt_base.max_command_gap_s)
            block_loop = base.loop_latency_s[WARMUP:]
            block_compute = controller.tick_compute_s[WARMUP:]
            wall = sum(record.wall_s for record in controller.episodes)
            rtt_us, loop_us = percentiles_us(block_rtt), percentiles_us(block_loop)
            floor_us, relay_us = percentiles_us(block_floor), percentiles_us(block_relayed)
            done.append(Block(
                zenoh_rtt_us=rtt_us,
                codec_relay_us=relay_us,
                loop_latency_us=loop_us,
                plumbing_floor_us=floor_us,
                controller_compute_us=percentiles_us(block_compute),
                ticks_per_s=controller.ticks / wall if wall else 0.0,
                loop_p99_over_rtt_p99=loop_us["p99"] / rtt_us["p99"],
                floor_p99_over_rtt_p99=floor_us["p99"] / rtt_us["p99"],
                relay_p99_over_rtt_p99=relay_us["p99"] / rtt_us["p99"],
                realtime_sample_to_command_us=_with_max(block_realtime),
                realtime_floor_us=_with_max(block_rt_floor),
            ))
            print(f"block {block + 1}/{blocks}: round trip p99 {rtt_us['p99']:.0f} us, loop "
                  f"p99 {loop_us['p99']:.0f} us, plumbing floor p99 {floor_us['p99']:.0f} us",
                  file=sys.stderr, flush=True)
            rtt += block_rtt
            relayed += block_relayed
            loop += block_loop
            floor += block_floor
            compute += block_compute
            realtime += block_realtime
            realtime_floor_s += block_rt_floor
            ticks_run += controller.ticks
            loop_wall += wall
    rtt_us, loop_us = percentiles_us(rtt), percentiles_us(loop)
    floor_us, compute_us = percentiles_us(floor), percentiles_us(compute)
    relay_us = percentiles_us(relayed)
    ratio = loop_us["p99"] / rtt_us["p99"]
    block_ratios = [block.loop_p99_over_rtt_p99 for block in done]
    report: dict[str, object] = {
        "zenoh_rtt_us": rtt_us,
        "loop_latency_us": loop_us,
        "ticks_per_s": ticks_run / loop_wall if loop_wall else 0.0,
        "loop_p99_over_rtt_p99": ratio,
        "target_ratio": TARGET_RATIO,
        "target_met": ratio <= TARGET_RATIO,
        "blocks_meeting_target": sum(r <= TARGET_RATIO for r in block_ratios),
        "block_ratio_median": float(np.median(block_ratios)),
        "codec_relay_us": relay_us,
        "relay_p99_over_rtt_p99": relay_us["p99"] / rtt_us["p99"],
        "plumbing_floor_us": floor_us,
        "floor_p99_over_rtt_p99": floor_us["p99"] / rtt_us["p99"],
        "controller_compute_us": compute_us,
        "blocks": [msgspec.to_builtins(block) for block in done],
        "payload_bytes": {"base_to_controller": sent, "controller_to_base": answered},
        "low_latency_transport": low_latency,
        "rtt_rounds": len(rtt),
        "loop_ticks": len(loop),
        "warmup_excluded_per_block": WARMUP,
        "realtime": realtime_report(realtime, realtime_floor_s, command_gap),
        "load_average_1_5_15_min": {"start": list(load_before), "end": list(os.getloadavg())},
        "cpus": os.cpu_count(),
    }
    (out / "latency.json").write_text(json_text(report))
    print(
        f"raw Zenoh round trip p50 {rtt_us['p50']:.0f} us, p99 {rtt_us['p99']:.0f} us; "
        f"control loop p50 {loop_us['p50']:.0f} us, p99 {loop_us['p99']:.0f} us "
        f"({ratio:.2f}x: target {TARGET_RATIO:g}x {'met' if ratio <= TARGET_RATIO else 'missed'}"
        f"; {report['blocks_meeting_target']} of {blocks} blocks met it), of it in the "
        f"controller p50 {compute_us['p50']:.0f} us, p99 {compute_us['p99']:.0f} us; "
        f"codec relay p50 {relay_us['p50']:.0f} us, p99 {relay_us['p99']:.0f} us "
        f"({relay_us['p99'] / rtt_us['p99']:.2f}x); plumbing floor (zero answered at once) "
        f"p50 {floor_us['p50']:.0f} us, p99 {floor_us['p99']:.0f} us "
        f"({floor_us['p99'] / rtt_us['p99']:.2f}x); "
        f"{report['ticks_per_s']:.0f} lockstep ticks/s; load average {load_before[0]:.1f} on "
        f"{os.cpu_count()} CPUs"
    )
    rt = report["realtime"]
    assert isinstance(rt, dict)
    loop_rt, floor_rt = rt["sample_to_command_us"], rt["plumbing_floor_us"]
    print(
        f"real time ({rt['samples']} samples every {rt['odometry_period_ms']:g} ms): sample to "
        f"command p50 {loop_rt['p50']:.0f} us, p99 {loop_rt['p99']:.0f} us, max "
        f"{loop_rt['max']:.0f} us; its floor p50 {floor_rt['p50']:.0f} us, p99 "
        f"{floor_rt['p99']:.0f} us ({rt['p99_over_floor_p99']:.2f}x: target "
        f"{REALTIME_TARGET_RATIO:g}x, max < {REALTIME_TARGET_MAX_S * 1e3:g} ms: "
        f"{'met' if rt['target_met'] else 'missed'}); longest gap between commands "
        f"{rt['max_command_gap_ms']:.0f} ms (deadman {rt['deadman_ms']:.0f} ms)"
    )
    return report


def _with_max(samples_s: list[float]) -> dict[str, float]:
    """p50, p99 and max of ``samples_s`` (seconds) in microseconds."""
    return {**percentiles_us(samples_s), "max": max(samples_s) * 1e6} if samples_s else {}


def realtime_report(
    realtime_s: list[float], floor_s: list[float], command_gap_s: float
) -> dict[str, object]:
    """The real-time figures pooled over the blocks, with their targets: p99 at most
    :data:`REALTIME_TARGET_RATIO` times the floor's, max under :data:`REALTIME_TARGET_MAX_S`,
    and no gap between two commands the deadman would stop the base for."""
    loop, floor = _with_max(realtime_s), _with_max(floor_s)
    ratio = loop["p99"] / floor["p99"] if loop and floor else math.nan
    deadman_s = SimBaseConfig().deadman_s
    return {
        "sample_to_command_us": loop,
        "plumbing_floor_us": floor,
        "p99_over_floor_p99": ratio,
        "max_command_gap_ms": command_gap_s * 1e3,
        "deadman_ms": deadman_s * 1e3,
        "samples": len(realtime_s),
        "odometry_period_ms": odometry_period_s() * 1e3,
        "target_met": bool(
            ratio <= REALTIME_TARGET_RATIO
            and loop["max"] < REALTIME_TARGET_MAX_S * 1e6
            and command_gap_s < deadman_s
        ),
    }


def main(argv: list[str]) -> int:
    """``sspql bench latency --out DIR [--rounds N] [--ticks N]``."""
    if argv[:1] == ["echo"]:
        return echo(argv[1], int(argv[2]), argv[3] == "1")
    if argv[:1] == ["relay"]:
        return relay(argv[1], argv[2] == "1")
    if argv[:1] == ["zero-realtime"]:
        return answer_zero_realtime(argv[1], argv[2] == "1")
    if argv[:1] == ["zero"]:
        return answer_zero(argv[1], int(argv[2]), argv[3] == "1")
    parser = argparse.ArgumentParser(prog="sspql bench latency", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument(
        "--rounds", type=int, default=10000, help="raw round trips timed, over all blocks"
    )
    parser.add_argument(
        "--ticks",
        type=int,
        default=10000,
        help=f"lockstep ticks run, over all blocks (the first {WARMUP} of each untimed)",
    )
    parser.add_argument(
        "--blocks", type=int, default=5, help="alternating blocks of round trips and ticks"
    )
    parser.add_argument(
        "--realtime-s", type=float, default=20.0,
        help="seconds of each real-time run per block (controller, then its floor)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--low-latency", action="store_true", help="Zenoh low-latency transport")
    args = parser.parse_args(argv)
    try:
        writable_dir("--out", args.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    run_latency(
        Path(args.out),
        rounds=args.rounds,
        ticks=args.ticks,
        blocks=args.blocks,
        seed=args.seed,
        low_latency=args.low_latency,
        realtime_s=args.realtime_s,
    )
    return 0
