"""``sspql bench fleet --out DIR``: what sharing buys a fleet, and what it costs.

Three parts, each on loopback Zenoh behind the fleet's ACL router, as ``sspql fleet`` runs:

- **learning**: ``--robots`` robots sharing against the same robots learning alone (same
  seeds, same router), ``--episodes`` whole-task episodes each, in ``--repeats`` alternating
  (sharing, alone) blocks of fresh seeds. Per robot: the episode from which its rolling success
  over ``--window`` episodes reaches 80%, and from which its rolling approach steps are within
  2x the optimal policy's (``--optimal-steps``; by default :data:`OPTIMAL_APPROACH_STEPS`,
  the epsilon-greedy optimal policy of the discretised task over the paper's approach
  configurations a and b, from :func:`bench.paper.optimal`). A robot that never gets there counts
  as ``episodes + 1`` (said in ``censored``). Means with 95% intervals over robots, and the
  ratio sharing / alone (goal: <= 0.4).
- **scaling**: for each fleet size of ``--sizes`` (2, 4, 8), one short run sharing and one
  alone (alternating): bytes per shared transition (msgpack payload; and with Zenoh's framing
  estimated from the batches' count), transitions shared per second by the fleet and learned
  per second by each controller, and the control loop's p99 (the base's tick-to-command
  latency) against the same robots alone.
- **absorb**: one robot (controller + simulated base) in a fleet with a synthetic member
  publishing sound batches at each rate of ``--rates`` (transitions/s), alternating with the
  same robot alone; per rate the transitions it learned per second and its loop p99 against the
  neighbouring solo block: the highest rate whose p99 stays within 10% of solo is reported.

Figures go to ``DIR/fleet_bench.json``; the runs' folders stay under ``DIR`` for inspection.
CPU time (user + sys of the children) and the load average are recorded beside wall time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from bench.stats import interval
from controller.fleet import keys
from controller.fleet.config import FleetConfig
from controller.fleet.messages import VERSION, SharedStep, TransitionBatch, encode
from controller.results import ControllerResult
from interfaces.keys import Keys
from interfaces.session import ZenohConfig, open_session
from runtime.options import refuse, writable_dir
from runtime.runs import write_atomically
from sim.base_node import SimBaseResult
from sim.fleet import (
    FleetRunConfig,
    deployment,
    first_window,
    fleet_router,
    robot_args,
    run_fleet,
    start_robots,
)
from sim.launch import Child, read_result, result_path

OPTIMAL_TASKS = ("approach_a", "approach_b")
OPTIMAL_APPROACH_STEPS = 39.3
"""The optimal policy's mean epsilon-greedy approach steps over configurations a (30.98) and b
(47.66): :func:`optimal_steps` with ``bench paper``'s budget (16 samples, 50 episodes, 3
refinements), 2026-12-17: 153 CPU-s, 5.4 min wall at load 5 on 2 cores; ``--optimal-steps -1``
measures it again."""

POOL = 1000
"""Distinct transitions of the synthetic member: about what 4 robots' approach models hold
after 10 episodes each (1,050 and 1,065 rows in the learning part's sharing run)."""

START_S = 60.0
"""Longest start-up of a controller (imports, restore, joining) before its block begins."""
ZENOH_OVERHEAD_BYTES = 12
"""Zenoh's framing per sample on an established TCP session (key id, header, length), an
estimate: the wire size is payload + this per batch."""


def cpu_children_s() -> float:
    """User + sys time of this process's finished children (s)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def optimal_steps(samples: int = 16, episodes: int = 50, rounds: int = 3) -> float:
    """Mean epsilon-greedy steps of the optimal approach policy over configurations a and b,
    with ``bench paper``'s default budget (minutes of CPU)."""
    from bench.paper import optimal  # noqa: PLC0415 - its pool and model sampling are heavy

    results = optimal(list(OPTIMAL_TASKS), samples, episodes, rounds, 0.1, 1)
    return float(np.mean([results[task]["optimal"] for task in OPTIMAL_TASKS]))


def _stat(values: Sequence[float]) -> dict[str, Any]:
    mean, low, high = interval(np.asarray(values, dtype=np.float64))
    return {"mean": float(mean), "ci95": [float(low), float(high)], "n": len(values),
            "values": list(values)}


def learning(out: Path, robots: int, episodes: int, repeats: int, window: int,
             max_ticks: int, optimal: float, seed: int) -> dict[str, Any]:
    """Part one: sharing against alone, alternating blocks of fresh seeds."""
    result: dict[str, Any] = {"robots": robots, "episodes": episodes, "repeats": repeats,
                              "window": window, "max_episode_ticks": max_ticks,
                              "optimal_approach_steps": optimal}
    per_mode: dict[str, dict[str, list[float]]] = {
        mode: {"success_80": [], "approach_2x": [], "censored_success": [],
               "censored_approach": []} for mode in ("sharing", "alone")}
    curves: dict[str, list[list[bool]]] = {"sharing": [], "alone": []}
    for block in range(repeats):
        for mode in ("sharing", "alone"):
            started, cpu = time.monotonic(), cpu_children_s()
            summary = run_fleet(FleetRunConfig(
                out=str(out / f"learning-{block}-{mode}"), robots=robots, episodes=episodes,
                seed=seed + 100 * block, share=mode == "sharing", max_episode_ticks=max_ticks,
                rerun="off", log_level="WARNING", window=window))
            print(f"learning block {block} {mode}: {time.monotonic() - started:.0f} s wall, "
                  f"{cpu_children_s() - cpu:.0f} CPU-s, load {os.getloadavg()[0]:.1f}",
                  flush=True)
            for robot in summary["per_robot"]:
                success = [float(s) for s in robot["success"]]
                steps = [float(s) for s in robot["approach_steps"]]
                curves[mode].append(robot["success"])
                hit = first_window(success, lambda m: m >= 0.8, window)
                near = first_window(steps, lambda m: m <= 2 * optimal, window)
                entry = per_mode[mode]
                entry["success_80"].append(hit or episodes + 1)
                entry["approach_2x"].append(near or episodes + 1)
                entry["censored_success"].append(float(hit is None))
                entry["censored_approach"].append(float(near is None))
    for mode, entry in per_mode.items():
        result[mode] = {
            "episodes_to_80_success": _stat(entry["success_80"]),
            "episodes_to_approach_within_2x": _stat(entry["approach_2x"]),
            "censored": {"success": int(sum(entry["censored_success"])),
                         "approach": int(sum(entry["censored_approach"]))},
            "success_per_episode": _mean_curve(curves[mode]),
        }
    for name in ("episodes_to_80_success", "episodes_to_approach_within_2x"):
        share, alone = result["sharing"][name]["mean"], result["alone"][name]["mean"]
        result[f"{name}_ratio"] = share / alone if alone else None
    return result


def _mean_curve(runs: list[list[bool]]) -> list[float]:
    """Success per episode index, the mean over the robots that finished that episode."""
    length = max((len(r) for r in runs), default=0)
    return [float(np.mean([r[i] for r in runs if len(r) > i])) for i in range(length)]


def _run_stats(summary: dict[str, Any]) -> dict[str, Any]:
    """Bytes, rates and loop p99 of one ``run_fleet`` summary."""
    p99 = []
    for robot in summary["per_robot"]:
        run = Path(robot["run_dir"])
        base = read_result(result_path(run, "sim-base"), SimBaseResult)
        if base is not None and base.loop_latency_s:
            p99.append(float(np.percentile(np.asarray(base.loop_latency_s) * 1e6, 99)))
    batches = sum(r.get("fleet", {}).get("sent_batches", 0) for r in summary["per_robot"])
    learned = [sum(r["fleet"]["absorbed"].values()) for r in summary["per_robot"] if "fleet" in r]
    sent = summary["shared_transitions"]
    return {
        "wall_s": summary["wall_s"],
        "shared_transitions": sent,
        "bytes_per_transition": summary["bytes_per_transition"],
        "wire_bytes_per_transition": ((summary["shared_bytes"] + ZENOH_OVERHEAD_BYTES * batches)
                                      / sent) if sent else None,
        "fleet_transitions_per_s": sent / summary["wall_s"],
        "learned_per_controller_per_s": float(np.mean(learned)) / summary["wall_s"]
        if learned else 0.0,
        "loop_p99_us": float(np.mean(p99)) if p99 else None,
    }


def scaling(out: Path, sizes: Sequence[int], ticks: int, seed: int) -> list[dict[str, Any]]:
    """Part two: per fleet size, a short run sharing and one alone."""
    rows = []
    for size in sizes:
        row: dict[str, Any] = {"robots": size}
        for mode in ("sharing", "alone"):
            started, cpu = time.monotonic(), cpu_children_s()
            summary = run_fleet(FleetRunConfig(
                out=str(out / f"scaling-{size}-{mode}"), robots=size, episodes=1, seed=seed,
                share=mode == "sharing", max_episode_ticks=ticks, rerun="off",
                log_level="WARNING"))
            row[mode] = _run_stats(summary) | {"cpu_s": cpu_children_s() - cpu,
                                               "load": os.getloadavg()[0]}
            print(f"scaling {size} robots {mode}: {time.monotonic() - started:.0f} s wall",
                  flush=True)
        share, alone = row["sharing"]["loop_p99_us"], row["alone"]["loop_p99_us"]
        row["loop_p99_ratio"] = share / alone if share and alone else None
        rows.append(row)
    return rows


def _wait_running(session: Any) -> None:
    """Wait (at most :data:`START_S`) until robot1's controller publishes its state: it is
    restored, has joined the fleet and runs episodes (so every block times the same phase)."""
    running = threading.Event()
    subscriber = session.declare_subscriber(Keys("robot1").controller_state,
                                            lambda _sample: running.set())
    try:
        if not running.wait(START_S):
            raise RuntimeError(f"the controller did not start within {START_S:g} s")
    finally:
        subscriber.undeclare()


def _publisher(session: Any, rate: float, seconds: float, batch: int, seed: int) -> int:
    """Publish sound batches as robot2 at ``rate`` transitions/s for ``seconds``; how many.
    The transitions are drawn from :data:`POOL` distinct ones, so the absorbing learner's
    model grows as a real fleet's does (uniform random ones would make every replan, its own
    included, ever slower, which no fleet of robots in one world would)."""
    rng = np.random.default_rng(seed)
    pool = rng.integers((432, 4, 432), size=(POOL, 3))
    sent, seq = 0, 1
    publisher = session.declare_publisher(keys.transitions("robot2"))
    try:
        started = time.monotonic()
        while (now := time.monotonic()) < started + seconds:
            if int((now - started) * rate) - sent < batch:  # full batches, as a busy member
                time.sleep(0.005)
                continue
            size = batch
            steps = [SharedStep(0, int(s), int(a), float(rng.normal(0, 0.1)), int(s_next), False)
                     for s, a, s_next in pool[rng.integers(POOL, size=size)]]
            publisher.put(encode(TransitionBatch(VERSION, "sim-fleet", "robot2", seq, steps)))
            seq += size
            sent += size
    finally:
        publisher.undeclare()
    return sent


def absorb_block(out: Path, rate: float, seconds: float, seed: int, batch: int) -> dict[str, Any]:
    """One robot for ``seconds`` of lockstep, in a fleet fed at ``rate`` (0: alone)."""
    config = FleetRunConfig(out=str(out), robots=1, episodes=1000, seed=seed, rerun="off",
                            log_level="WARNING", max_episode_ticks=6000)
    robot = start_robots(config)[0]
    try:
        with fleet_router(out / "fleet", ["robot1", "robot2"]) as (endpoint, credentials):
            fleet = None
            if rate:
                fleet = FleetConfig(name="sim-fleet", members=("robot1", "robot2"),
                                    stats_file=str(robot.stats_file))
            file = out / "robot1.toml"
            write_atomically(file, deployment(robot, endpoint, credentials, fleet).encode())
            for name, args in robot_args(robot, endpoint, file).items():
                robot.children[name] = Child(name, args, robot.run_dir / f"{name}.log",
                                             lock=robot.lock if name == "controller" else None)
            with open_session(ZenohConfig(mode="client", connect=[endpoint],
                                          config_file=str(credentials["robot2-controller"]))
                              ) as member:
                try:
                    _wait_running(member)
                    sent = _publisher(member, rate, seconds, batch, seed) if rate else 0
                except RuntimeError as error:  # a slow start on a loaded machine
                    return {"rate": rate, "error": str(error), "learned_per_s": 0.0,
                            "loop_p99_us": None, "ticks": 0, "load": os.getloadavg()[0]}
                if not rate:
                    time.sleep(seconds)
            for role in ("controller", "sim-base"):
                robot.children[role].stop()
    finally:
        for child in robot.children.values():
            with contextlib.suppress(Exception):
                child.stop()
        robot.lock.close()
    base = read_result(result_path(robot.run_dir, "sim-base"), SimBaseResult)
    controller = read_result(result_path(robot.run_dir, "controller"), ControllerResult)
    learned = 0
    if robot.stats_file.exists():
        stats = json.loads(robot.stats_file.read_text())
        learned = sum(stats["absorbed"].values())
    latency = np.asarray(base.loop_latency_s if base else [], dtype=float) * 1e6
    return {
        "rate": rate, "sent": sent, "learned": learned, "learned_per_s": learned / seconds,
        "ticks": controller.ticks if controller else 0,
        "loop_p50_us": float(np.percentile(latency, 50)) if latency.size else None,
        "loop_p99_us": float(np.percentile(latency, 99)) if latency.size else None,
        "controller_cpu_s": controller.cpu_s if controller else None,
        "load": os.getloadavg()[0],
    }


def absorb(out: Path, rates: Sequence[float], seconds: float, seed: int,
           batch: int) -> dict[str, Any]:
    """Part three: alone, rate 1, alone, rate 2, ..., alone."""
    blocks = []
    for index, rate in enumerate([0.0, *[r for x in rates for r in (x, 0.0)]]):
        block = absorb_block(out / f"absorb-{index:02d}-{rate:g}", rate, seconds, seed, batch)
        blocks.append(block)
        write_atomically(out / "absorb_blocks.json", msgspec.json.encode(blocks))
        print(f"absorb {rate:g}/s: learned {block['learned_per_s']:.0f}/s, "
              f"{block['ticks']} ticks, loop p99 {block['loop_p99_us'] or 0:.0f} us, load "
              f"{block['load']:.1f} {block.get('error', '')}", flush=True)
    rows, within = [], None
    for i in range(1, len(blocks), 2):
        solo = [b["loop_p99_us"] for b in (blocks[i - 1], blocks[i + 1]) if b["loop_p99_us"]]
        ratio = blocks[i]["loop_p99_us"] / float(np.mean(solo)) if solo and blocks[i][
            "loop_p99_us"] else None
        rows.append({**blocks[i], "solo_p99_us": float(np.mean(solo)) if solo else None,
                     "p99_ratio": ratio})
        if ratio is not None and ratio <= 1.1:
            within = max(within or 0.0, blocks[i]["learned_per_s"])
    return {"seconds": seconds, "blocks": blocks, "rates": rows,
            "max_learned_per_s_within_10pct": within}


def main(argv: list[str]) -> int:
    """``sspql bench fleet --out DIR``."""
    parser = argparse.ArgumentParser(prog="sspql bench fleet", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="results directory")
    parser.add_argument("--robots", type=int, default=4, help="robots of the learning part")
    parser.add_argument("--episodes", type=int, default=6, help="episodes per robot")
    parser.add_argument("--repeats", type=int, default=1, help="blocks of fresh seeds")
    parser.add_argument("--window", type=int, default=3, help="rolling window (episodes)")
    parser.add_argument("--max-episode-ticks", type=int, default=6000)
    parser.add_argument("--optimal-steps", type=float, default=OPTIMAL_APPROACH_STEPS,
                        help="the optimal policy's approach steps (-1: compute them again)")
    parser.add_argument("--sizes", default="2,4,8", help="fleet sizes of the scaling part")
    parser.add_argument("--scaling-ticks", type=int, default=2000)
    parser.add_argument("--rates", default="250,500", help="absorb part: transitions/s")
    parser.add_argument("--absorb-s", type=float, default=15.0, help="seconds per absorb block")
    parser.add_argument("--parts", default="learning,scaling,absorb")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    parts = set(args.parts.split(","))
    try:
        writable_dir("--out", args.out)
        if not parts <= {"learning", "scaling", "absorb"}:
            raise ValueError(f"--parts: unknown part in {args.parts!r}")
        sizes = [int(n) for n in args.sizes.split(",") if n]
        rates = [float(r) for r in args.rates.split(",") if r]
    except ValueError as error:
        return refuse(parser.prog, error)
    results: dict[str, Any] = {"load_at_start": os.getloadavg()[0]}
    path = args.out / "fleet_bench.json"
    started, cpu = time.monotonic(), cpu_children_s()
    if "learning" in parts:
        optimal = args.optimal_steps if args.optimal_steps >= 0 else optimal_steps()
        results["learning"] = learning(args.out, args.robots, args.episodes, args.repeats,
                                       args.window, args.max_episode_ticks, optimal, args.seed)
        write_atomically(path, msgspec.json.format(msgspec.json.encode(results)))
    if "scaling" in parts:
        results["scaling"] = scaling(args.out, sizes, args.scaling_ticks, args.seed)
        write_atomically(path, msgspec.json.format(msgspec.json.encode(results)))
    if "absorb" in parts:
        results["absorb"] = absorb(args.out, rates, args.absorb_s, args.seed, 64)
    results |= {"wall_s": time.monotonic() - started, "children_cpu_s": cpu_children_s() - cpu,
                "load_at_end": os.getloadavg()[0]}
    write_atomically(path, msgspec.json.format(msgspec.json.encode(results)))
    print(report(results))
    return 0


def report(results: dict[str, Any]) -> str:
    """A few lines of the figures."""
    lines = []
    if "learning" in results:
        r = results["learning"]
        for name in ("episodes_to_80_success", "episodes_to_approach_within_2x"):
            share, alone = r["sharing"][name], r["alone"][name]
            lines.append(f"{name}: sharing {share['mean']:.2f} {share['ci95']}, alone "
                         f"{alone['mean']:.2f} {alone['ci95']}, ratio {r[f'{name}_ratio']}")
    for row in results.get("scaling", []):
        s = row["sharing"]
        lines.append(f"{row['robots']} robots: {s['bytes_per_transition']} B/transition, "
                     f"{s['fleet_transitions_per_s']:.0f} shared/s, each learns "
                     f"{s['learned_per_controller_per_s']:.0f}/s, loop p99 ratio "
                     f"{row['loop_p99_ratio']}")
    if "absorb" in results:
        lines.append(f"absorbed within 10% of solo p99: "
                     f"{results['absorb']['max_learned_per_s_within_10pct']} transitions/s")
    return "\n".join(lines)
