"""``sspql fleet``: N robots (controller and simulated base each) that learn together on
loopback Zenoh.

The launcher runs a Zenoh router in its own process on a free ``tcp/127.0.0.1`` port, with the
fleet's access control (:mod:`controller.fleet.acl`: fresh passwords for every node in
``DIR/fleet/credentials``, mode 0600), and starts, for robot ``robot<i>`` (``i`` = 1..N, seed
``S + i - 1``: different worlds of the same kind), ``sspql sim-base`` and ``sspql controller``
as ``sspql sim`` does, both from the robot's deployment file ``DIR/fleet/robot<i>.toml``:
Zenoh clients of the router with their own credentials, and a ``[fleet]`` section: every
controller shares the transitions it journals and learns the others' (:mod:`controller.fleet`).
``--solo`` runs the same robots, seeds and router without sharing (the benchmark's baseline).

Written into ``DIR``:

- ``robot<i>/runs/NNN/``: each robot's run as ``sspql sim`` writes it (``summary.json``,
  ``episodes.jsonl``, ``recording.rrd``, logs, run log); ``robot<i>/state``: its learned
  state (journals, snapshots and the fleet ledger ``fleet.sqlite``), resumed by the next run;
- ``fleet.json``: per robot and pooled over robots, success and approach steps per episode,
  their rolling success, the episode it first reaches 80%, and what each member sent,
  learned (from whom) and dropped; bytes per shared transition;
- ``fleet/recording.rrd``: the fleet as the router saw it: every robot's sub-task, state and
  episode, and each batch of transitions shared (``fleet/<robot>/shared``, a log line per
  batch saying whose); each robot's own recording shows its world and learner.

A progress line per robot and finished episode goes to stderr. On SIGINT/SIGTERM every
controller is stopped first, then every base; each robot's summary says how its run ended.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import secrets
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from controller import outcomes
from controller.durable import DirectoryLock
from controller.fleet import keys
from controller.fleet.acl import fleet_router_config, user, write_credentials
from controller.fleet.config import FleetConfig
from controller.fleet.member import FleetStats
from controller.fleet.messages import TransitionBatch, decode_batch
from controller.results import ControllerResult, EpisodeRecord
from interfaces.codec import MessageError, decode
from interfaces.messages import ControllerState
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.node import Shutdown
from runtime.options import check_at_least, refuse, writable_dir
from runtime.processes import free_port
from runtime.recording.parts import RunRecording
from runtime.runs import new_run, write_atomically
from sim.base_node import SimBaseResult
from sim.launch import (
    POLL_S,
    Child,
    Interrupted,
    RunFailed,
    SimRunConfig,
    finish,
    json_text,
    node_args,
    read_records,
    read_result,
    result_path,
    summarise,
)

ROLLING = 5
"""Episodes in the rolling window of "episodes to 80% success" (as ``bench paper``)."""

FLEET_FILE = "fleet.json"


class FleetRunConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One ``sspql fleet`` run: ``robots`` robots of ``episodes`` episodes each, robot ``i``
    seeded ``seed + i - 1``; ``share`` False runs them alone. The rest as ``sspql sim``."""

    out: str
    robots: int = 2
    episodes: int = 5
    seed: int = 0
    share: bool = True
    learner: str = "sspql"
    task: str = "robot"
    max_episode_ticks: int = 15000
    timeout_s: float = 0.0
    rerun: str = "file"
    log_level: str = "INFO"
    batch: int = 64
    window: int = ROLLING

    def __post_init__(self) -> None:
        check_at_least("--robots", self.robots, 1)
        check_at_least("--window", self.window, 1)
        self.robot_run(1)  # every option sspql sim checks, checked the same way

    def names(self) -> list[str]:
        """The robots' names: ``robot1`` .. ``robotN``."""
        return [f"robot{i}" for i in range(1, self.robots + 1)]

    def robot_run(self, index: int) -> SimRunConfig:
        """Robot ``index`` (1-based) as an ``sspql sim`` run of its own."""
        out = Path(self.out) / f"robot{index}"
        return SimRunConfig(
            out=str(out), state_dir=str(out / "state"), episodes=self.episodes,
            seed=self.seed + index - 1, learner=self.learner, task=self.task,
            max_episode_ticks=self.max_episode_ticks, log_level=self.log_level, rerun=self.rerun)


@dataclass
class Robot:
    """One robot of the run: its ``sspql sim`` config, run folder, processes and records."""

    name: str
    config: SimRunConfig
    run_dir: Path
    lock: DirectoryLock
    recording: RunRecording
    children: dict[str, Child] = field(default_factory=dict)
    records: list[EpisodeRecord] = field(default_factory=list)
    done: bool = False

    @property
    def stats_file(self) -> Path:
        return self.run_dir / "fleet-stats.json"


def deployment(robot: Robot, router: str, credentials: dict[str, Path],
               fleet: FleetConfig | None) -> str:
    """``robot``'s deployment file (TOML, checked by ``sspql config check``): both nodes
    Zenoh clients of the ``router`` with their own credentials, its state directory, a
    simulated base, and the ``[fleet]`` it shares with (None: alone)."""
    lines = [
        f"robot = {json.dumps(robot.name)}",
        "",
        "[zenoh.default]",
        'mode = "client"',
        f"connect = [{json.dumps(router)}]",
        "",
        "[zenoh_files]",
        f"controller = {json.dumps(str(credentials[user(robot.name, 'controller')]))}",
        f"sim-base = {json.dumps(str(credentials[user(robot.name, 'base')]))}",
        "",
        "[state]",
        f"dir = {json.dumps(robot.config.state_dir)}",
        "",
        "[sim]",
    ]
    if fleet is not None:
        lines += ["", "[fleet]", *(f"{name} = {json.dumps(value)}" for name, value in
                                   msgspec.to_builtins(fleet).items())]
    return "\n".join(lines) + "\n"


def robot_args(robot: Robot, router: str, file: Path) -> dict[str, list[str]]:
    """``sspql sim``'s command lines for ``robot``, both nodes run from its deployment
    ``file`` (a client of the ``router``; the base connects instead of listening)."""
    args = node_args(robot.config, router, robot.run_dir, robot.recording)
    base = args["sim-base"]
    base[base.index("--listen")] = "--connect"
    for role in ("sim-base", "controller"):
        args[role] = [role, "--config", str(file), *args[role][1:]]
    return args


class FleetView:
    """The fleet's recording (``fleet/recording.rrd``), fed by a viewer session: each robot's
    controller state and each batch shared, logged by the launcher's loop."""

    def __init__(self, path: Path, names: Sequence[str], sink: str) -> None:
        self.names = list(names)
        self.started = time.monotonic()
        self.shared = dict.fromkeys(names, 0)
        self._queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._stream: Any = None
        if sink != "off":
            import rerun as rr  # noqa: PLC0415 - heavy, and only with a recording

            self._rr = rr
            self._stream = rr.RecordingStream("sspql-fleet", recording_id=secrets.token_hex(8))
            self._stream.set_log_tick_enabled(False)  # one timeline: wall_time
            self._stream.set_log_time_enabled(False)
            self._stream.save(str(path))
            self._stream.set_time("wall_time", duration=0.0)
            for name in names:
                self._stream.log(f"fleet/{name}/shared", rr.SeriesLines(names=[name]),
                                 static=True)

    def subscribe(self, session: zenoh.Session) -> list[Any]:
        """Declare the view's subscribers on ``session`` (a viewer's)."""
        def push(sample: zenoh.Sample) -> None:
            self._queue.put((str(sample.key_expr), sample.payload.to_bytes()))

        return [session.declare_subscriber(keys.TRANSITIONS_ALL, push),
                session.declare_subscriber("sspql/@v1/*/controller/state", push)]

    def drain(self) -> None:
        """Log what arrived since the last call."""
        while True:
            try:
                key, payload = self._queue.get_nowait()
            except queue.Empty:
                return
            robot = key.split("/")[2]
            if robot not in self.shared:
                continue
            if key.endswith("/fleet/transitions"):
                with contextlib.suppress(ValueError):
                    self._batch(robot, decode_batch(payload))
            else:
                with contextlib.suppress(MessageError):
                    self._state(robot, decode(payload, ControllerState))

    def _batch(self, robot: str, batch: TransitionBatch) -> None:
        self.shared[robot] += len(batch.steps)
        if self._stream is None:
            return
        rr = self._rr
        self._stream.set_time("wall_time", duration=time.monotonic() - self.started)
        self._stream.log(f"fleet/{robot}/shared", rr.Scalars(self.shared[robot]))
        last = batch.first_seq + len(batch.steps) - 1
        self._stream.log("fleet/log", rr.TextLog(
            f"{robot} shared {len(batch.steps)} transitions (#{batch.first_seq}-{last}) "
            f"with {', '.join(n for n in self.names if n != robot) or 'nobody'}"))

    def _state(self, robot: str, state: ControllerState) -> None:
        if self._stream is None:
            return
        rr = self._rr
        self._stream.set_time("wall_time", duration=time.monotonic() - self.started)
        self._stream.log(f"fleet/{robot}/episode", rr.Scalars(state.episode))
        self._stream.log(f"fleet/{robot}/step", rr.Scalars(state.step))
        self._stream.log(f"fleet/{robot}/subtask", rr.TextLog(
            f"{state.subtask} state {state.state} action {state.action}"))

    def finish(self, stats: dict[str, FleetStats]) -> None:
        """Log who learned how much from whom, and close the file."""
        if self._stream is None:
            return
        rr = self._rr
        for member, stat in stats.items():
            for origin in sorted({*stat.absorbed, *stat.from_snapshots}):
                total = stat.absorbed.get(origin, 0) + stat.from_snapshots.get(origin, 0)
                self._stream.log(f"fleet/{member}/learned_from/{origin}", rr.Scalars(total))
        self._stream.flush()
        self._stream.disconnect()


def rolling(success: Sequence[bool], window: int) -> list[float]:
    """Success over the last ``window`` episodes (fewer at the start), per episode."""
    return [float(np.mean(success[max(0, i + 1 - window):i + 1])) for i in range(len(success))]


def first_window(values: Sequence[float], ok: Callable[[float], bool],
                 window: int) -> int | None:
    """The episode (1-based) at which the mean of ``values`` over the last ``window``
    episodes (a full window only) first satisfies ``ok``; None if it never does."""
    for last in range(window, len(values) + 1):
        if ok(float(np.mean(values[last - window:last]))):
            return last
    return None


def curves(records: Sequence[EpisodeRecord], window: int) -> dict[str, Any]:
    """A robot's learning curve: success and approach steps per finished episode."""
    finished = [r for r in records if r.outcome != outcomes.INTERRUPTED]
    success = [r.success for r in finished]
    return {
        "episodes": [r.episode for r in finished],
        "success": success,
        "approach_steps": [r.steps.get("approach", 0) for r in finished],
        "outcomes": [r.outcome for r in finished],
        "rolling_success": rolling(success, window),
        "episodes_to_80": first_window([float(s) for s in success], lambda m: m >= 0.8,
                                       window),
    }


def pooled(per_robot: Sequence[dict[str, Any]], window: int) -> dict[str, Any]:
    """Per episode index, the mean over robots (of the robots that finished that episode)."""
    length = max((len(r["success"]) for r in per_robot), default=0)

    def mean(name: str, i: int) -> float:
        return float(np.mean([r[name][i] for r in per_robot if len(r[name]) > i]))

    success = [mean("success", i) for i in range(length)]
    return {
        "success": success,
        "approach_steps": [mean("approach_steps", i) for i in range(length)],
        "rolling_success": [float(np.mean(success[max(0, i + 1 - window):i + 1]))
                            for i in range(length)],
    }


def fleet_summary(config: FleetRunConfig, robots: Sequence[Robot], wall_s: float,
                  stats: dict[str, FleetStats]) -> dict[str, Any]:
    """``fleet.json``: the run's curves per robot and pooled, and what sharing carried."""
    per_robot = []
    for robot in robots:
        entry = {"robot": robot.name, "seed": robot.config.seed, "run_dir": str(robot.run_dir),
                 **curves(read_records(robot.run_dir / "episodes.jsonl"), config.window)}
        if robot.name in stats:
            entry["fleet"] = msgspec.to_builtins(stats[robot.name])
        per_robot.append(entry)
    sent = sum(s.sent_transitions for s in stats.values())
    sent_bytes = sum(s.sent_bytes for s in stats.values())
    reached = [r["episodes_to_80"] for r in per_robot]
    return {
        "robots": config.robots,
        "episodes": config.episodes,
        "seed": config.seed,
        "share": config.share,
        "window": config.window,
        "wall_s": wall_s,
        "per_robot": per_robot,
        "pooled": pooled(per_robot, config.window),
        "episodes_to_80": reached,
        "shared_transitions": sent,
        "shared_bytes": sent_bytes,
        "bytes_per_transition": sent_bytes / sent if sent else None,
        "dropped": {name: s.dropped for name, s in stats.items()},
    }


@contextlib.contextmanager
def fleet_router(directory: Path, names: Sequence[str]) -> Iterator[tuple[str, dict[str, Path]]]:
    """The fleet's router on a free loopback port, with fresh credentials for every node;
    yields its endpoint and the credentials files by user."""
    credentials = write_credentials(directory / "credentials", names)
    endpoint = loopback(free_port())
    config = fleet_router_config(names, endpoint, str(credentials["dictionary"]),
                                 secrets.token_urlsafe(18))
    with zenoh.open(config):
        yield endpoint, credentials


def start_robots(config: FleetRunConfig) -> list[Robot]:
    """Each robot's lock on its state, new run folder and recording (nothing started yet);
    :class:`~controller.durable.StateLocked` when another process writes a robot's state."""
    robots: list[Robot] = []
    try:
        for index, name in enumerate(config.names(), start=1):
            run = config.robot_run(index)
            lock = DirectoryLock(run.state_dir)
            try:
                run_dir = new_run(run.out)
            except BaseException:
                lock.close()
                raise
            robots.append(Robot(name, run, run_dir, lock, RunRecording(run.rerun, run_dir)))
    except BaseException:
        for robot in robots:
            robot.lock.close()
        raise
    return robots


def run_fleet(config: FleetRunConfig, *, shutdown: Shutdown | None = None) -> dict[str, Any]:
    """Run the fleet until every controller has its episodes; returns ``fleet.json``'s
    content (also written). :class:`RunFailed` on a child's failure or the timeout,
    :class:`Interrupted` on a signal; the children are stopped and every summary written in
    any case."""
    out = Path(config.out)
    directory = out / "fleet"
    directory.mkdir(parents=True, exist_ok=True)
    shutdown = shutdown or Shutdown()
    started = time.monotonic()
    deadline = started + config.timeout_s if config.timeout_s else float("inf")
    names = config.names()
    robots = start_robots(config)
    view = FleetView(directory / "recording.rrd", names, config.rerun)
    ended = "failed"
    try:
        with (
            shutdown.handling_signals(),
            fleet_router(directory, names) as (endpoint, credentials),
            open_session(ZenohConfig(mode="client", connect=[endpoint],
                                     config_file=str(credentials["viewer"]))) as viewer,
        ):
            watching = view.subscribe(viewer)
            try:
                _start(config, robots, endpoint, credentials, directory)
                _follow(config, robots, view, shutdown, deadline, started)
            finally:
                _stop(robots)
                for subscriber in watching:
                    subscriber.undeclare()
        ended = "finished"
    except Interrupted:
        ended = "interrupted"
        raise
    except KeyboardInterrupt:
        ended = "interrupted"
        raise Interrupted(signal.SIGINT, out / FLEET_FILE) from None
    finally:
        stats = _write_summaries(robots, ended, started)
        view.finish(stats)
        summary = fleet_summary(config, robots, time.monotonic() - started, stats)
        summary["ended"] = ended
        write_atomically(out / FLEET_FILE, json_text(summary).encode())
        for robot in robots:
            robot.lock.close()
    return summary


def _start(config: FleetRunConfig, robots: Sequence[Robot], endpoint: str,
           credentials: dict[str, Path], directory: Path) -> None:
    """Write each robot's deployment file and start its base, then its controller."""
    for robot in robots:
        fleet = None
        if config.share:
            fleet = FleetConfig(name="sim-fleet", members=tuple(config.names()),
                                batch=config.batch, stats_file=str(robot.stats_file))
        file = directory / f"{robot.name}.toml"
        write_atomically(file, deployment(robot, endpoint, credentials, fleet).encode())
        for name, args in robot_args(robot, endpoint, file).items():
            robot.children[name] = Child(name, args, robot.run_dir / f"{name}.log",
                                         lock=robot.lock if name == "controller" else None)


def _follow(config: FleetRunConfig, robots: Sequence[Robot], view: FleetView,
            shutdown: Shutdown, deadline: float, started: float) -> None:
    """Print a line per robot and finished episode until every controller is done."""
    while not all(robot.done for robot in robots):
        view.drain()
        for robot in robots:
            latest = read_records(robot.run_dir / "episodes.jsonl")
            for record in latest[len(robot.records):]:
                done = sum(1 for r in latest[:latest.index(record) + 1]
                           if r.outcome != outcomes.INTERRUPTED)
                print(f"{robot.name} episode {record.episode}: {record.outcome} after "
                      f"{sum(record.ticks.values())} ticks ({done}/{config.episodes}, "
                      f"{time.monotonic() - started:.1f} s)", file=sys.stderr, flush=True)
            robot.records = latest
            if robot.done:
                continue
            code = robot.children["controller"].exited()
            if code == 0:
                robot.done = True
                robot.children["sim-base"].stop()
                continue
            for child in robot.children.values():
                if child.exited() is not None:
                    raise RunFailed(f"{robot.name} {child.name} exited with {child.exited()}:\n"
                                    f"{child.tail()}")
        if shutdown.requested:
            raise Interrupted(shutdown.signal or signal.SIGINT, Path(config.out) / FLEET_FILE)
        if time.monotonic() > deadline:
            raise RunFailed(f"timed out after {config.timeout_s:g} s")
        time.sleep(POLL_S)
    view.drain()


def _stop(robots: Sequence[Robot]) -> None:
    """Every controller first (each sends zero velocity and leaves the fleet), then bases."""
    for role in ("controller", "sim-base"):
        for robot in robots:
            if role in robot.children:
                robot.children[role].stop()


def _write_summaries(robots: Sequence[Robot], ended: str,
                     started: float) -> dict[str, FleetStats]:
    """Each robot's ``summary.json`` as ``sspql sim`` writes it; the members' stats."""
    stats: dict[str, FleetStats] = {}
    for robot in robots:
        robot.recording.finish()
        summary = summarise(
            read_records(robot.run_dir / "episodes.jsonl"), time.monotonic() - started,
            read_result(result_path(robot.run_dir, "controller"), ControllerResult),
            read_result(result_path(robot.run_dir, "sim-base"), SimBaseResult))
        summary |= {"ended": ended if not robot.done else "finished",
                    "run_dir": str(robot.run_dir), "state_dir": robot.config.state_dir,
                    "mcap": ""}
        write_atomically(robot.run_dir / "summary.json", json_text(summary).encode())
        if robot.stats_file.exists():
            stats[robot.name] = msgspec.json.decode(robot.stats_file.read_bytes(),
                                                    type=FleetStats)
    return stats


def format_fleet(summary: dict[str, Any]) -> str:
    """A table: per robot its success per episode, when it reached 80%, what it shared."""
    rows = [f"{'robot':>8}  {'seed':>4}  {'in goal':>8}  {'80% at':>6}  {'sent':>6}  "
            f"{'learned':>8}  success per episode"]
    for entry in summary["per_robot"]:
        stats = entry.get("fleet", {})
        learned = sum(stats.get("absorbed", {}).values()) + sum(
            stats.get("from_snapshots", {}).values())
        marks = "".join("#" if s else "." for s in entry["success"])
        rows.append(f"{entry['robot']:>8}  {entry['seed']:>4}  "
                    f"{sum(entry['success']):>3} / {len(entry['success']):<2}  "
                    f"{entry['episodes_to_80'] or '-':>6}  {stats.get('sent_transitions', 0):>6}"
                    f"  {learned:>8}  {marks}")
    per = summary["bytes_per_transition"]
    rows.append(f"{'sharing' if summary['share'] else 'alone'}: "
                f"{summary['shared_transitions']} transitions shared"
                + (f", {per:.1f} bytes each" if per else "")
                + f"; wall {summary['wall_s']:.1f} s; pooled success "
                + " ".join(f"{s:.2f}" for s in summary["pooled"]["success"]))
    return "\n".join(rows)


def main(argv: list[str]) -> int:
    """``sspql fleet --robots N --episodes E --seed S --out DIR``."""
    parser = argparse.ArgumentParser(prog="sspql fleet", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--robots", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="robot i's seed is SEED + i - 1")
    parser.add_argument("--solo", action="store_true", help="the same robots, not sharing")
    parser.add_argument("--learner", default="sspql")
    parser.add_argument("--task", default="robot", help="the robot's task or the paper's")
    parser.add_argument("--max-episode-ticks", type=int, default=15000)
    parser.add_argument("--timeout", type=float, default=0.0, help="give up after N s (0: never)")
    parser.add_argument("--batch", type=int, default=64, help="transitions per shared message")
    parser.add_argument("--rerun", default="file", choices=["file", "off"])
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    try:
        config = FleetRunConfig(
            out=args.out, robots=args.robots, episodes=args.episodes, seed=args.seed,
            share=not args.solo, learner=args.learner, task=args.task,
            max_episode_ticks=args.max_episode_ticks, timeout_s=args.timeout,
            rerun=args.rerun, log_level=args.log_level, batch=args.batch)
        try:
            FleetConfig(batch=config.batch)
        except ValueError as error:
            raise ValueError(f"--batch: {error}") from None
        writable_dir("--out", config.out)
    except ValueError as error:
        return refuse(parser.prog, error)
    return finish("sspql fleet", lambda: run_fleet(config), format_fleet,
                  "every node shut down; what finished is in")
