"""``sspql bench latency --out DIR``: Zenoh round trip and control-loop latency on loopback.

Measured in one run, each between two processes on 127.0.0.1:

- ``zenoh_rtt_us``: the raw round trip. This process publishes a payload as large as one
  tick's sensor samples on ``bench/ping``; an echo process (``python -m bench.latency echo``)
  answers from its Zenoh callback with a payload as large as a ``cmd_vel``. The time is from
  ``put`` to the answer arriving in this process's main thread through the same kind of
  inbox queue every node receives through. Half the rounds are timed before the control loop
  and half after it, so a change in the machine's load during the run shows in both figures
  (each half is reported too).
- ``loop_latency_us``: the control loop. ``sspql sim-base`` and ``sspql controller`` run
  lockstep episodes; the base times each tick from its first sample leaving (before it is
  encoded) to the controller's command for that tick arriving and being decoded
  (perception, task and learner included; ticks the base had to resend are left out).
- ``ticks_per_s``: lockstep ticks per second of that run.
- ``controller_compute_us``: the part of the loop spent in the controller, from a tick's
  last sample leaving its inbox to the command being sent (task, perception, learner).

The first :data:`WARMUP` round trips and ticks are not timed. The load average is recorded:
the nodes share the machine, and the tails (p99) follow its load. Target: loop p99 at most
twice the raw round trip's p99. ``target_met`` is judged against the p99 of each half of the
round trips: true if the loop meets the target against both, false if against neither, null
(inconclusive: the load changed during the run) otherwise. Written to ``DIR/latency.json``.
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
import time
from pathlib import Path

from controller.node import ControllerResult
from interfaces.codec import encode
from interfaces.keys import Keys
from interfaces.messages import BlobList, CmdVel, Odometry, SimTruth, SonarScan
from interfaces.recording import RunRecording
from interfaces.session import ZenohConfig, loopback, open_session
from sim.base_node import SimBaseResult
from sim.launch import (
    Child,
    SimRunConfig,
    free_port,
    json_text,
    percentiles_us,
    read_records,
    read_result,
    result_path,
    running,
)

PING = f"{Keys('bench').root}/ping"
PONG = f"{Keys('bench').root}/pong"
WARMUP = 200
"""Round trips, and lockstep ticks, discarded before timing (routes, caches, first
allocations, publisher declarations)."""

TARGET_RATIO = 2.0
"""The target: loop p99 at most this many times the raw round trip's p99."""


def tick_payload_sizes() -> tuple[int, int]:
    """Bytes one lockstep tick sends each way: the base's samples, the controller's command."""
    sonar = SonarScan(ranges=[2.5] * 16, ages=[0.0] * 16, valid=[True] * 16, max_range=5.0,
                      stamp=1.0, tick=1)
    blobs = BlobList(blobs=[], stamp=1.0, tick=1)
    truth = SimTruth(episode=0, tick=1, box_in_goal=False, robot_x=1.0, robot_y=1.0,
                     robot_theta=0.1, box_x=2.0, box_y=2.0, box_theta=0.0, stamp=1.0)
    odom = Odometry(x=1.0, y=1.0, theta=0.1, linear=0.1, angular=0.1, stamp=1.0, tick=1)
    command = CmdVel(linear=0.1, angular=0.1, tick=1, stamp=1.0)
    return sum(len(encode(m)) for m in (sonar, blobs, truth, odom)), len(encode(command))


def echo(endpoint: str, reply_size: int, low_latency: bool) -> int:
    """The echo process: answer every ping from the callback; stops when stdin closes."""
    with open_session(ZenohConfig(connect=[endpoint], low_latency=low_latency)) as session:
        reply = b"r" * reply_size
        publisher = session.declare_publisher(PONG, express=True)
        session.declare_subscriber(PING, lambda _sample: publisher.put(reply))
        print("ready", flush=True)
        sys.stdin.read()  # the parent closes our stdin to stop us
    return 0


def zenoh_rtt(
    rounds: int, payload_size: int, reply_size: int, out: Path, *, low_latency: bool
) -> list[float]:
    """Round-trip times (s) of ``rounds`` pings to an echo process (after :data:`WARMUP`)."""
    endpoint = loopback(free_port())
    inbox: queue.SimpleQueue[object] = queue.SimpleQueue()  # as interfaces.node's inbox
    with open_session(ZenohConfig(listen=[endpoint], low_latency=low_latency)) as session:
        session.declare_subscriber(PONG, lambda sample: inbox.put_nowait(sample))
        publisher = session.declare_publisher(PING, express=True)
        child = Child(
            "echo",
            ["bench", "latency", "echo", endpoint, str(reply_size), str(int(low_latency))],
            out / "echo.log",
            stdin=True,
        )
        try:
            payload = b"p" * payload_size
            deadline = time.monotonic() + 30.0
            while True:  # until the echo's route exists
                publisher.put(payload)
                try:
                    inbox.get(timeout=0.1)
                    break
                except queue.Empty:
                    if time.monotonic() > deadline or child.exited() is not None:
                        raise RuntimeError(f"no echo:\n{child.tail()}") from None
            times = []
            for i in range(WARMUP + rounds):
                start = time.perf_counter()
                publisher.put(payload)
                inbox.get(timeout=5.0)
                if i >= WARMUP:
                    times.append(time.perf_counter() - start)
            return times
        finally:
            child.stop()


def control_loop(
    ticks: int, seed: int, out: Path, *, low_latency: bool
) -> tuple[SimBaseResult, ControllerResult]:
    """Run lockstep episodes of ``ticks`` ticks in total between the two node processes."""
    episode_ticks = 2000
    config = SimRunConfig(
        out=str(out),
        episodes=max(1, ticks // episode_ticks),
        seed=seed,
        max_episode_ticks=episode_ticks,
        rerun="off",
        low_latency=low_latency,
        log_level="WARNING",
    )
    records = out / "episodes.jsonl"
    for stale in (records, result_path(out, "controller"), result_path(out, "sim-base")):
        stale.unlink(missing_ok=True)
    with running(config, out, RunRecording("off", out)) as children:
        controller = children["controller"]
        deadline = time.monotonic() + 600.0
        while controller.exited() is None:
            if time.monotonic() > deadline or children["sim-base"].exited() is not None:
                raise RuntimeError(f"control loop run failed:\n{controller.tail()}")
            time.sleep(0.1)
        if controller.exited() != 0:
            raise RuntimeError(f"controller failed:\n{controller.tail()}")
    base = read_result(result_path(out, "sim-base"), SimBaseResult)
    result = read_result(result_path(out, "controller"), ControllerResult)
    if base is None or result is None or not read_records(records):
        raise RuntimeError("a node wrote no result")
    return base, result


def run_latency(
    out: Path, *, rounds: int, ticks: int, seed: int, low_latency: bool = False
) -> dict[str, object]:
    """Measure both and write ``out/latency.json``; returns what it wrote."""
    if ticks <= WARMUP or rounds < 2:
        raise ValueError(f"need ticks > {WARMUP} and rounds >= 2, got {ticks} and {rounds}")
    out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    sent, answered = tick_payload_sizes()
    rtt_before = zenoh_rtt(rounds // 2, sent, answered, out, low_latency=low_latency)
    base, controller = control_loop(ticks, seed, out, low_latency=low_latency)
    rtt_after = zenoh_rtt(rounds - rounds // 2, sent, answered, out, low_latency=low_latency)
    rtt = rtt_before + rtt_after
    loop = base.loop_latency_s[WARMUP:]
    episode_wall = sum(record.wall_s for record in controller.episodes)
    rtt_us, loop_us = percentiles_us(rtt), percentiles_us(loop)
    compute_us = percentiles_us(controller.tick_compute_s[WARMUP:])
    ratio = loop_us["p99"] / rtt_us["p99"]
    before_us, after_us = percentiles_us(rtt_before), percentiles_us(rtt_after)
    verdict = _verdict(loop_us["p99"], before_us["p99"], after_us["p99"])
    report: dict[str, object] = {
        "zenoh_rtt_us": rtt_us,
        "loop_latency_us": loop_us,
        "ticks_per_s": controller.ticks / episode_wall if episode_wall else 0.0,
        "loop_p99_over_rtt_p99": ratio,
        "target_met": verdict,
        "zenoh_rtt_before_loop_us": before_us,
        "zenoh_rtt_after_loop_us": after_us,
        "controller_compute_us": compute_us,
        "payload_bytes": {"base_to_controller": sent, "controller_to_base": answered},
        "low_latency_transport": low_latency,
        "rtt_rounds": len(rtt),
        "loop_ticks": len(loop),
        "warmup_excluded": WARMUP,
        "load_average_1_5_15_min": {"start": list(load_before), "end": list(os.getloadavg())},
        "cpus": os.cpu_count(),
    }
    (out / "latency.json").write_text(json_text(report))
    print(
        f"raw Zenoh round trip p50 {rtt_us['p50']:.0f} us, p99 {rtt_us['p99']:.0f} us; "
        f"control loop p50 {loop_us['p50']:.0f} us, p99 {loop_us['p99']:.0f} us "
        f"({ratio:.2f}x: target {TARGET_RATIO:g}x {_VERDICT_TEXT[verdict]}),"
        f" of it in the controller p50 {compute_us['p50']:.0f} us, p99 "
        f"{compute_us['p99']:.0f} us; {report['ticks_per_s']:.0f} lockstep ticks/s; "
        f"load average {load_before[0]:.1f} on {os.cpu_count()} CPUs"
    )
    return report


def _verdict(loop_p99: float, *rtt_p99: float) -> bool | None:
    """Whether ``loop_p99`` meets the target against every reference in ``rtt_p99`` (True),
    none of them (False), or only some (None)."""
    met = {loop_p99 <= TARGET_RATIO * reference for reference in rtt_p99}
    return met.pop() if len(met) == 1 else None


_VERDICT_TEXT = {
    True: "met",
    False: "missed",
    None: "inconclusive: met against one half of the round trips only (the load changed)",
}


def main(argv: list[str]) -> int:
    """``sspql bench latency --out DIR [--rounds N] [--ticks N]``."""
    if argv[:1] == ["echo"]:
        return echo(argv[1], int(argv[2]), argv[3] == "1")
    parser = argparse.ArgumentParser(prog="sspql bench latency", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument(
        "--rounds", type=int, default=10000, help="raw round trips timed (half before the loop)"
    )
    parser.add_argument(
        "--ticks", type=int, default=10000, help=f"lockstep ticks run (the first {WARMUP} untimed)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--low-latency", action="store_true", help="Zenoh low-latency transport")
    args = parser.parse_args(argv)
    run_latency(
        Path(args.out),
        rounds=args.rounds,
        ticks=args.ticks,
        seed=args.seed,
        low_latency=args.low_latency,
    )
    return 0
