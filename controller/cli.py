"""``sspql controller``: perception, task, learners and motion primitives as one Zenoh node.

The command line of :mod:`controller.node`: its options over a base setup (a deployment
file's, given by :mod:`sspql.nodes`, or the defaults), the paths it writes checked before any
work, and the run under systemd's notify protocol.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import msgspec

from controller.config import ControllerConfig, LearnerConfig, StateConfig, Wiring
from controller.durable import JournalError, StateError
from controller.learners import LEARNED_SUBTASKS
from controller.node import run_controller
from controller.recorder import task_recording
from controller.runlog import add_arguments as add_runlog_arguments
from controller.runlog import from_arguments as open_runlog
from controller.task import presets
from runtime.node import configure_logging, supervised, write_result
from runtime.options import refuse, writable_dir, writable_parent
from runtime.recording.flags import add_arguments as add_recording_arguments
from runtime.recording.flags import from_arguments as open_recording
from runtime.setup import NodeSetup, add_node_arguments, given, session_and_level


@dataclass(frozen=True)
class ControllerSetup(NodeSetup[ControllerConfig]):
    """What a controller process runs with: its configuration, Zenoh session and log level,
    and how it is wired into its deployment."""

    wiring: Wiring = Wiring()


def parse_args(
    argv: Sequence[str],
    base: ControllerSetup | None = None,
    *,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> tuple[ControllerSetup, argparse.Namespace]:
    """The controller's setup from the command line: each option given replaces its value in
    ``base`` (a deployment file's, or the defaults); also the other options (recording,
    result). ``parents`` add options handled by the caller (``--config``). An option whose
    ``dest`` is a field of :class:`ControllerConfig` or :class:`Wiring` replaces that field
    (:func:`runtime.setup.given`)."""
    parser = argparse.ArgumentParser(
        prog="sspql controller", description=__doc__.split("\n")[0], parents=list(parents)
    )
    add_node_arguments(parser)
    parser.add_argument(
        "--mode", choices=["lockstep", "realtime"], help="default: lockstep, realtime with --no-sim"
    )
    parser.add_argument("--no-sim", action="store_true", help="no simulator (a real robot)")
    parser.add_argument(
        "--drivers", type=_names,
        help="comma-separated driver nodes that must be alive (default: sim-base)"
    )
    parser.add_argument(
        "--task",
        dest="preset",
        choices=presets.TASKS,
        help="the robot's task (the default) or the paper's (controller/task/presets.py)",
    )
    parser.add_argument("--learner", help="learner of both sub-tasks (default: sspql)")
    parser.add_argument("--seed", type=int, help="seed of approach's learner, turn's is +1 (0)")
    parser.add_argument("--episodes", type=int, help="episodes to run (default 0: until stopped)")
    parser.add_argument("--max-episode-ticks", type=int, help="default 0: no limit")
    parser.add_argument("--stale", dest="stale_s", type=float,
                        help="seconds before data is stale (0.5)")
    parser.add_argument("--episodes-file", help="append episode records (JSON lines)")
    parser.add_argument("--state-dir", help="keep the learned state here (default: in memory)")
    add_recording_arguments(parser)
    add_runlog_arguments(parser)
    parser.add_argument("--result", default="", help="write the run's result (JSON) here")
    args = parser.parse_args(argv)
    config = base.config if base else ControllerConfig()
    try:
        if args.preset is not None:
            config = presets.task_config(config, args.preset)
        config = msgspec.structs.replace(given(config, args), **_learners(config, args))
        wiring = _wiring(given(base.wiring if base else Wiring(), args), args)
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    zenoh, level = session_and_level(args, base, listens=False)
    return ControllerSetup(config, zenoh, level, wiring), args


def _names(text: str) -> tuple[str, ...]:
    """A comma-separated list of node names."""
    return tuple(name for name in text.split(",") if name)


def _learners(config: ControllerConfig, args: argparse.Namespace) -> dict[str, LearnerConfig]:
    """Each learned sub-task's learner with ``--learner`` (its own default parameters) and
    ``--seed`` (+1 per sub-task) applied."""
    changes: dict[str, LearnerConfig] = {}
    for offset, subtask in enumerate(LEARNED_SUBTASKS):
        learner: LearnerConfig = getattr(config, subtask)
        if args.learner is not None and args.learner != learner.name:
            learner = LearnerConfig(args.learner, learner.seed)
        if args.seed is not None:
            learner = msgspec.structs.replace(learner, seed=args.seed + offset)
        changes[subtask] = learner
    return changes


def _wiring(wiring: Wiring, args: argparse.Namespace) -> Wiring:
    """``wiring`` with ``--no-sim`` (real time unless ``--mode`` says otherwise) and
    ``--state-dir`` applied."""
    if args.no_sim:
        wiring = msgspec.structs.replace(wiring, sim=False, mode=args.mode or "realtime")
    if args.state_dir is not None:
        state = msgspec.structs.replace(wiring.state or StateConfig(), dir=args.state_dir)
        wiring = msgspec.structs.replace(wiring, state=state)
    return wiring


def main(
    argv: Sequence[str],
    base: ControllerSetup | None = None,
    *,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> int:
    """``sspql controller [options]``: run the node under systemd's notify protocol when
    systemd started it (READY once restored and listening, WATCHDOG from the loop, STATUS
    with its state line, STOPPING on the way out)."""
    setup, args = parse_args(argv, base, parents=parents)
    try:  # every path the run writes, before any work (named as the user gave it)
        if setup.wiring.state is not None:
            option = "--state-dir" if args.state_dir is not None else "state.dir"
            writable_dir(option, setup.wiring.state.dir)
        for option, path in (("--episodes-file", setup.config.episodes_file),
                             ("--result", args.result)):
            if path:
                writable_parent(option, path)
    except ValueError as error:
        return refuse("sspql controller", error)
    configure_logging(setup.log_level)
    with open_recording(args) as recording, open_runlog(args) as runlog, \
            supervised() as hooks:
        observer = None
        if recording.enabled or runlog is not None:
            observer = functools.partial(task_recording, recording, runlog=runlog)
        try:
            result = run_controller(setup.config, setup.wiring, setup.zenoh, hooks=hooks,
                                    observer=observer)
        except (StateError, JournalError) as error:  # the learned state cannot be used
            print(f"sspql controller: {error}", file=sys.stderr)
            return 1
    result.recorder_cpu_s = recording.cpu_s  # known once the recording has closed
    if args.result:
        write_result(args.result, result)
    return 0
