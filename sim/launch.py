"""``sspql sim``: the controller and the simulated base as two processes on loopback Zenoh.

The launcher picks a free port on 127.0.0.1, starts ``sspql sim-base`` listening on it and
``sspql controller`` connecting to it (``sys.executable -m sspql.cli``, each in its own
session, with the parent-death signal set so neither outlives the launcher), and follows the
controller's episode records for a progress bar on stderr. When the controller has run its
episodes it exits by itself; then the base is stopped. On SIGINT or SIGTERM, a child's failure
or the timeout, the controller is stopped first (it sends zero velocity, then closes its
session), then the base; a child that does not exit in time is killed.

Each run writes into a new numbered folder ``RUN = DIR/runs/NNN`` (:mod:`runtime.runs`), so a
rerun keeps the records of the earlier ones: ``RUN/episodes.jsonl`` (a line per finished
episode, appended by the controller as it ends), ``RUN/summary.json`` (steps per sub-task and
episode, wall time, lockstep ticks per second; written also when the run is interrupted or
fails, with ``ended`` saying so) and each child's log ``RUN/<node>.log``.

Learning is durable: the controller keeps its learners in ``--state-dir`` (default
``DIR/state``, shared by the runs; see ``sspql state show DIR/state``), so a run that is
stopped or crashes, or a second run with the same ``--out``, goes on learning (and numbering
episodes) where the last one stopped; ``sspql state reset DIR/state --yes`` starts afresh.

Both nodes record to one Rerun recording (``--rerun``, default ``file``): the launcher hands
them one recording id, each writes its part, and the parts are merged into
``RUN/recording.rrd`` once both have exited (:class:`runtime.recording.parts.RunRecording`).
The controller also writes its run log, ``RUN/runlog.bin`` (:mod:`controller.runlog`), which
``sspql export mcap RUN`` turns into ROS 2 messages; with ``--mcap`` a third process
(``sspql export mcap --follow``) writes ``RUN/run.mcap`` as the run goes.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, Literal, TypeVar

import msgspec
import numpy as np

from controller import outcomes
from controller.config import LearnerConfig
from controller.durable import DirectoryLock, StateError
from controller.results import SUBTASKS, ControllerResult, EpisodeRecord
from controller.ros2.export import MCAP_FILE
from controller.runlog import RUNLOG_FILE
from controller.task import presets
from controller.task.agents import LEARNED_SUBTASKS as LEARNED
from interfaces.session import loopback
from runtime.node import Shutdown
from runtime.options import (
    check_at_least,
    check_bindable,
    check_port,
    refuse,
    writable_dir,
)
from runtime.processes import die_with_parent, free_port, stop_child
from runtime.recording.flags import add_arguments as add_recording_arguments
from runtime.recording.parts import RunRecording
from runtime.recording.sinks import parse_sink
from runtime.runs import new_run, write_atomically
from sim.base_node import SimBaseResult
from sim.world import SCENARIOS

R = TypeVar("R", bound=msgspec.Struct)
S = TypeVar("S")

POLL_S = 0.1
"""How often the launcher looks at its children and the episode records."""

STOP_GRACE_S = 5.0
"""How long a child may take to exit after SIGTERM before it is killed."""

EXPORT_CATCH_UP_S = 60.0
"""How long the MCAP exporter may take, once the controller has stopped, to convert the rest
of the run log before it is killed (its file then lacks its summary)."""



class SimRunConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One ``sspql sim`` run. ``out`` holds the numbered run folders; ``max_episode_ticks``
    bounds an episode (0: none); ``timeout_s`` the whole run (0: none); ``port`` 0 picks a
    free one; ``state_dir`` '' learns in memory (``sspql sim`` defaults it to ``out/state``).
    A bad value is a ValueError naming the ``sspql sim`` option that sets it."""

    out: str
    state_dir: str = ""
    episodes: int = 5
    seed: int = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    learner: str = "sspql"
    task: str = "robot"
    """The task configuration (``controller.task.presets``): the robot's or the paper's."""
    scenarios: str = "a,b"
    max_episode_ticks: int = 15000
    timeout_s: float = 0.0
    port: int = 0
    low_latency: bool = False
    log_level: str = "INFO"
    rerun: str = "file"
    """Rerun sink of the run (``runtime.recording.sinks.parse_sink``)."""
    recording_id: str = ""
    """Recording id shared by both nodes ('' : a new one)."""
    mcap: bool = False
    """Also write ``out/run.mcap`` (ROS 2 messages) while the run goes."""

    def __post_init__(self) -> None:
        try:
            parse_sink(self.rerun)
        except ValueError as error:
            raise ValueError(f"--rerun: {error}") from None
        try:
            presets.undone(self.task)
        except ValueError as error:
            raise ValueError(f"--task: {error}") from None
        check_at_least("--episodes", self.episodes, 1)
        check_at_least("--seed", self.seed, 0)
        check_at_least("--max-episode-ticks", self.max_episode_ticks, 0)
        check_at_least("--timeout", self.timeout_s, 0)
        check_port("--port", self.port, free=True)
        try:
            LearnerConfig(self.learner)  # the controller's own check of the name
        except ValueError as error:
            raise ValueError(f"--learner: {error}") from None
        scenario_names(self.scenarios)
        if not isinstance(logging.getLevelName(self.log_level.upper()), int):
            raise ValueError(f"--log-level: unknown level {self.log_level!r}")


def scenario_names(text: str) -> tuple[str, ...]:
    """The scenarios of a ``--scenarios a,b`` option; ``ValueError`` naming it unless each is
    known and there is one at least."""
    names = tuple(name for name in text.split(",") if name)
    unknown = [name for name in names if name not in SCENARIOS]
    if unknown or not names:
        problem = f"unknown scenario {unknown[0]!r}" if unknown else "names no scenario"
        raise ValueError(f"--scenarios: {problem} (known: {', '.join(SCENARIOS)})")
    return names


class RunFailed(RuntimeError):
    """A child process failed or the run timed out; the text says which."""


class Child:
    """One node process, logging to ``log_path``; stopped by SIGTERM, killed if it lingers.

    With ``stdin`` the child gets a pipe that :meth:`stop` closes first (a polite stop for
    helpers that wait on their standard input). With ``lock`` the child is handed that
    writer lock (the launcher's), so it writes under it instead of contending for it."""

    def __init__(
        self,
        name: str,
        args: list[str],
        log_path: Path,
        *,
        stdin: bool = False,
        lock: DirectoryLock | None = None,
    ) -> None:
        self.name = name
        self.log_path = log_path
        self._log: IO[bytes] = log_path.open("wb")
        handed, fds = lock.inherit_env() if lock is not None else ({}, ())
        self.process = subprocess.Popen(  # noqa: S603 - our own entry point
            [sys.executable, "-m", "sspql.cli", *args],
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **handed},
            pass_fds=fds,
            start_new_session=True,
            preexec_fn=die_with_parent if sys.platform == "linux" else None,  # noqa: PLW1509
        )

    def exited(self) -> int | None:
        """The exit code if the process has ended, else None."""
        return self.process.poll()

    def stop(self) -> int:
        """SIGTERM, wait up to :data:`STOP_GRACE_S`, then SIGKILL; returns the exit code."""
        if self.process.stdin is not None:
            with contextlib.suppress(OSError):
                self.process.stdin.close()
        code = stop_child(self.process, STOP_GRACE_S)
        self._log.close()
        return code

    def tail(self, lines: int = 15) -> str:
        """The end of the child's log, for error messages."""
        text = self.log_path.read_text(errors="replace").splitlines()
        return "\n".join(f"  {self.name}: {line}" for line in text[-lines:])


def result_path(out: Path, node: str) -> Path:
    """Where a node writes its result (JSON) when it exits."""
    return out / f"{node}.result.json"


def node_args(
    config: SimRunConfig, endpoint: str, out: Path, recording: RunRecording
) -> dict[str, list[str]]:
    """Command lines of the base (listening) and the controller (connecting)."""
    common = ["--seed", str(config.seed), "--mode", config.mode, "--log-level", config.log_level]
    if config.low_latency:
        common.append("--low-latency")
    return {
        "sim-base": [
            "sim-base",
            "--listen",
            endpoint,
            "--scenarios",
            config.scenarios,
            "--result",
            str(result_path(out, "sim-base")),
            *recording.arguments("sim-base"),
            *common,
        ],
        "controller": [
            "controller",
            "--connect",
            endpoint,
            "--learner",
            config.learner,
            "--task",
            config.task,
            "--episodes",
            str(config.episodes),
            "--max-episode-ticks",
            str(config.max_episode_ticks),
            "--episodes-file",
            str(out / "episodes.jsonl"),
            *(["--state-dir", config.state_dir] if config.state_dir else []),
            "--result",
            str(result_path(out, "controller")),
            "--runlog",
            str(out / RUNLOG_FILE),
            *recording.arguments("controller"),
            *common,
        ],
        **({"export": ["export", "mcap", str(out), "--follow", "--out", str(out / MCAP_FILE)]}
           if config.mcap else {}),
    }


@contextlib.contextmanager
def running(
    config: SimRunConfig, out: Path, recording: RunRecording, lock: DirectoryLock | None = None
) -> Iterator[dict[str, Child]]:
    """Start base, controller (handed the state directory's ``lock``) and the MCAP exporter if
    asked; on leaving, stop the controller first, then the base, then the exporter once it has
    converted the rest of the run log."""
    endpoint = loopback(config.port or free_port())
    children: dict[str, Child] = {}
    try:
        for name, args in node_args(config, endpoint, out, recording).items():
            children[name] = Child(name, args, out / f"{name}.log",
                                   lock=lock if name == "controller" else None)
        yield children
    finally:
        for name in ("controller", "sim-base"):
            if name in children:
                children[name].stop()
        if "export" in children:  # the log is complete: SIGTERM has it convert the rest
            exporter = children["export"].process
            with contextlib.suppress(ProcessLookupError, subprocess.TimeoutExpired):
                exporter.send_signal(signal.SIGTERM)
                exporter.wait(timeout=EXPORT_CATCH_UP_S)
            children["export"].stop()


class Progress:
    """A one-line progress bar on stderr (a line per episode when stderr is not a terminal)."""

    WIDTH = 30

    def __init__(self, total: int, stream: IO[str] = sys.stderr) -> None:
        self.total = total
        self.stream = stream
        self.tty = stream.isatty()
        self.started = time.monotonic()

    def update(self, records: list[EpisodeRecord], new: list[EpisodeRecord]) -> None:
        """Redraw with ``records`` so far; ``new`` are the records added since last time."""
        done = sum(1 for r in records if r.outcome != outcomes.INTERRUPTED)
        elapsed = time.monotonic() - self.started
        if self.tty:
            filled = self.WIDTH * done // self.total
            bar = "#" * filled + "." * (self.WIDTH - filled)
            print(f"\r[{bar}] {done}/{self.total} episodes  {elapsed:5.1f} s", end="",
                  file=self.stream, flush=True)
            return
        for record in new:
            print(f"episode {record.episode}: {record.outcome} after "
                  f"{sum(record.ticks.values())} ticks ({done}/{self.total}, {elapsed:.1f} s)",
                  file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar's line."""
        if self.tty:
            print(file=self.stream, flush=True)


def read_records(path: Path) -> list[EpisodeRecord]:
    """Every complete line of the controller's episode records (a partial last line waits)."""
    if not path.exists():
        return []
    lines = path.read_bytes().split(b"\n")[:-1]
    return [msgspec.json.decode(line, type=EpisodeRecord) for line in lines if line]


def summarise(
    records: list[EpisodeRecord],
    wall_s: float,
    controller: ControllerResult | None = None,
    base: SimBaseResult | None = None,
) -> dict[str, Any]:
    """The summary: steps per sub-task per finished episode (learning steps of approach and
    turn, control ticks of the rule sub-tasks search and push), ticks, outcomes, rates, and
    from the nodes' results (when they wrote one) their dropped samples and loop latency."""
    finished = [r for r in records if r.outcome != outcomes.INTERRUPTED]
    steps = {
        str(s): [(r.steps if s in LEARNED else r.ticks)[str(s)] for r in finished]
        for s in SUBTASKS
    }
    total_ticks = sum(sum(r.ticks.values()) for r in records)
    episode_wall = sum(r.wall_s for r in records)
    return {
        "steps": steps,
        "steps_unit": {str(s): "learning steps" if s in LEARNED else "ticks" for s in SUBTASKS},
        "episodes": [r.episode for r in finished],
        "ticks": [sum(r.ticks.values()) for r in finished],
        "outcomes": [r.outcome for r in finished],
        "pushes": [r.pushes for r in finished],
        "success": [r.success for r in finished],
        "scenarios": [r.scenario for r in finished],
        "interrupted": [r.episode for r in records if r.outcome == outcomes.INTERRUPTED],
        "wall_s": wall_s,
        "ticks_per_s": total_ticks / episode_wall if episode_wall > 0 else 0.0,
        "dropped": {
            name: result.dropped
            for name, result in (("controller", controller), ("sim-base", base))
            if result is not None
        },
        "loop_latency_us": percentiles_us(base.loop_latency_s) if base else {},
    }


def percentiles_us(samples_s: list[float]) -> dict[str, float]:
    """p50 and p99 of ``samples_s`` (seconds) in microseconds; empty without samples."""
    if not samples_s:
        return {}
    p50, p99 = np.percentile(np.asarray(samples_s) * 1e6, [50, 99])
    return {"p50": float(p50), "p99": float(p99)}


def read_result(path: Path, kind: type[R]) -> R | None:
    """A node's result file, or None if it wrote none (it was killed)."""
    if not path.exists():
        return None
    return msgspec.json.decode(path.read_bytes(), type=kind)


class Interrupted(Exception):
    """The run was stopped by a signal (``signum``: SIGINT or SIGTERM); what it finished is
    in ``summary`` (the run's ``summary.json``)."""

    def __init__(self, signum: int, summary: Path) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum
        self.summary = summary


def finish(prog: str, run: Callable[[], S], show: Callable[[S], str], stopped: str) -> int:
    """The exit status of a launched run (``sspql sim``, ``sspql fleet``): 0 with ``show`` of
    what ``run`` returned printed; 1 with the reason when a node failed or the state was
    refused; ``128 + signal`` when a signal stopped it, saying ``stopped`` (how the nodes
    ended) and where what finished is."""
    try:
        summary = run()
    except (RunFailed, StateError) as error:
        print(f"{prog}: {error}", file=sys.stderr)
        return 1
    except Interrupted as stop:
        print(f"{prog}: {stop}; {stopped} {stop.summary}", file=sys.stderr)
        return 128 + stop.signum
    print(show(summary))
    return 0


def run_sim(config: SimRunConfig, *, shutdown: Shutdown | None = None) -> dict[str, Any]:
    """Run the two nodes in a new run folder of ``config.out`` until the controller has its
    episodes; returns the summary (with ``run_dir``), also written to ``RUN/summary.json``.

    Raises :class:`RunFailed` on a child failure or timeout and :class:`Interrupted` when
    stopped by a signal; the children are stopped in any case and ``summary.json`` is written
    first, with every episode finished so far and ``ended`` saying how the run ended. Raises
    :class:`~controller.durable.StateLocked` at once, before anything is touched, when another
    process writes to the state directory (the launcher holds its lock for the whole run and
    hands it to the controller)."""
    lock = DirectoryLock(config.state_dir) if config.state_dir else None
    try:
        return _run_locked(config, shutdown, lock)
    finally:
        if lock is not None:
            lock.close()


def _run_locked(
    config: SimRunConfig, shutdown: Shutdown | None, lock: DirectoryLock | None
) -> dict[str, Any]:
    run_dir = new_run(config.out)
    records_path, summary_path = run_dir / "episodes.jsonl", run_dir / "summary.json"
    shutdown = shutdown or Shutdown()
    started = time.monotonic()
    deadline = started + config.timeout_s if config.timeout_s else math.inf
    progress = Progress(config.episodes)
    records: list[EpisodeRecord] = []
    recording = RunRecording(config.rerun, run_dir, config.recording_id or None)
    ended = "failed"  # until it is known to be otherwise
    try:
        with (
            contextlib.ExitStack() as finishing,
            shutdown.handling_signals(),
            running(config, run_dir, recording, lock) as children,
        ):
            finishing.callback(recording.finish)  # once both nodes have exited, even on failure
            try:
                while True:
                    latest = read_records(records_path)
                    if len(latest) != len(records):
                        progress.update(latest, latest[len(records):])
                        records = latest
                    controller_rc = children["controller"].exited()
                    if controller_rc == 0:
                        break
                    for child in children.values():
                        code = child.exited()
                        if code is not None and (code != 0 or child.name != "export"):
                            raise RunFailed(f"{child.name} exited with {code}:\n{child.tail()}")
                    if shutdown.requested:
                        raise Interrupted(shutdown.signal or signal.SIGINT, summary_path)
                    if time.monotonic() > deadline:
                        raise RunFailed(f"timed out after {config.timeout_s:g} s")
                    time.sleep(POLL_S)
            finally:
                progress.close()
        ended = "finished"
    except Interrupted:
        ended = "interrupted"
        raise
    except KeyboardInterrupt:  # a SIGINT before the signal handlers were set
        ended = "interrupted"
        raise Interrupted(signal.SIGINT, summary_path) from None
    finally:
        summary = summarise(
            read_records(records_path),
            time.monotonic() - started,
            read_result(result_path(run_dir, "controller"), ControllerResult),
            read_result(result_path(run_dir, "sim-base"), SimBaseResult),
        )
        summary |= {"ended": ended, "run_dir": str(run_dir), "state_dir": config.state_dir}
        summary["mcap"] = str(run_dir / MCAP_FILE) if config.mcap else ""
        write_atomically(summary_path, json_text(summary).encode())
    return summary


def json_text(value: Any) -> str:
    """Pretty JSON with a final newline."""
    return msgspec.json.format(msgspec.json.encode(value), indent=2).decode() + "\n"


def format_summary(summary: dict[str, Any]) -> str:
    """A readable table of the run: one row per episode, then totals."""
    steps = summary["steps"]
    names = list(steps)
    header = f"{'episode':>7}  {'scenario':>8}  {'outcome':>16}  " + "  ".join(
        f"{name:>8}" for name in names
    )
    rows = [header]
    for i, outcome in enumerate(summary["outcomes"]):
        row = f"{summary['episodes'][i]:>7}  {summary['scenarios'][i]:>8}  {outcome:>16}  "
        rows.append(row + "  ".join(f"{steps[name][i]:>8}" for name in names))
    successes = sum(summary["success"])
    rows += [
        "(approach and turn: learning steps; search and push: control ticks)",
        f"box in goal in {successes} of {len(summary['outcomes'])} episodes"
        + (f", {len(summary['interrupted'])} interrupted" if summary["interrupted"] else ""),
        outcomes.push_line(p for pushes in summary.get("pushes", []) for p in pushes),
        f"wall {summary['wall_s']:.1f} s, {summary['ticks_per_s']:.0f} ticks/s"
        + _latency_text(summary["loop_latency_us"]),
        f"malformed samples dropped: {sum(sum(d.values()) for d in summary['dropped'].values())}"
        f"; written {Path(summary['run_dir']) / 'summary.json'}",
    ]
    if summary.get("mcap"):
        rows.append(f"ROS 2 messages in {summary['mcap']} (see README: Foxglove, PlotJuggler, "
                    "ros2 bag play)")
    if summary["state_dir"]:
        rows.append(f"learned state in {summary['state_dir']} (sspql state show "
                    f"{summary['state_dir']})")
    return "\n".join(rows)


def _latency_text(latency: dict[str, float]) -> str:
    if not latency:
        return ""
    return f", loop latency p50 {latency['p50']:.0f} us, p99 {latency['p99']:.0f} us"


def main(argv: list[str]) -> int:
    """``sspql sim --episodes E --seed S --out DIR``."""
    parser = argparse.ArgumentParser(prog="sspql sim", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument(
        "--state-dir", default="", help="the learned state, resumed if present (default: OUT/state)"
    )
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    parser.add_argument("--learner", default="sspql")
    parser.add_argument(
        "--task", default="robot", choices=presets.TASKS, help="the robot's task or the paper's"
    )
    parser.add_argument("--scenarios", default="a,b", help="scenarios cycled per episode")
    parser.add_argument(
        "--max-episode-ticks", type=int, default=15000, help="end an episode after N ticks"
    )
    parser.add_argument("--timeout", type=float, default=0.0, help="give up after N s (0: never)")
    parser.add_argument("--port", type=int, default=0, help="loopback port (0: a free one)")
    parser.add_argument("--low-latency", action="store_true", help="Zenoh low-latency transport")
    parser.add_argument("--log-level", default="INFO", help="the nodes' log level")
    add_recording_arguments(parser, default="file")
    parser.add_argument("--mcap", action="store_true",
                        help=f"also write OUT/{MCAP_FILE} (ROS 2 messages) as the run goes")
    args = parser.parse_args(argv)
    try:
        config = SimRunConfig(
            out=args.out,
            state_dir=args.state_dir or str(Path(args.out) / "state"),
            episodes=args.episodes,
            seed=args.seed,
            mode=args.mode,
            learner=args.learner,
            task=args.task,
            scenarios=args.scenarios,
            max_episode_ticks=args.max_episode_ticks,
            timeout_s=args.timeout,
            port=args.port,
            low_latency=args.low_latency,
            log_level=args.log_level,
            rerun=args.rerun,
            recording_id=args.recording_id or "",
            mcap=args.mcap,
        )
        if config.port:
            check_bindable("--port", config.port)
        writable_dir("--out", config.out)
        writable_dir("--state-dir", config.state_dir)
    except ValueError as error:
        return refuse(parser.prog, error)
    return finish("sspql sim", lambda: run_sim(config), format_summary,
                  "both nodes shut down; every finished episode is in")
