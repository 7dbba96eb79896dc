"""Safety in the loop across processes: a base that dies, a controller that dies, garbage.

Each test starts real node processes (``processes`` kills them at the end, pass or fail) and
watches them with a :class:`~support.nodes.Probe` of its own, connected to every node
directly (multicast and gossip are off, so peers only meet when they connect).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
from pathlib import Path

import msgspec
import numpy as np
import pytest
from support.nodes import KEYS, Probe, node_args
from support.processes import ProcessGroup

from controller.results import EpisodeRecord
from interfaces.codec import encode
from interfaces.keys import Keys
from interfaces.messages import (
    BlobList,
    CmdVel,
    ControllerState,
    EpisodeRequest,
    EStop,
    Message,
    NodeStatus,
    Odometry,
    SimFrame,
    SimTruth,
    SonarScan,
)
from interfaces.session import loopback
from runtime.processes import free_port

pytestmark = pytest.mark.slow

START_S = 30.0
"""Deadline for a node to start and be seen (imports take seconds on a loaded machine)."""

DEADMAN_S = 0.5


def _kill(child: subprocess.Popen[bytes]) -> None:
    """SIGKILL a node (no chance to clean up)."""
    os.killpg(child.pid, signal.SIGKILL)
    child.wait(timeout=10)


def test_base_killed_mid_episode_pauses_the_controller_until_a_new_base_comes(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    base_ep, ctl_ep = loopback(free_port()), loopback(free_port())
    records = tmp_path / "episodes.jsonl"
    processes.start(
        *node_args("controller", base_ep, "--listen", ctl_ep, "--episodes-file", str(records))
    )
    base = processes.start(*node_args("sim-base", base_ep))
    with Probe([base_ep, ctl_ep]) as probe:
        states = probe.watch(KEYS.controller_state, ControllerState)
        commands = probe.watch(KEYS.cmd_vel, CmdVel)
        status = probe.watch(KEYS.status("controller"), NodeStatus)
        probe.wait(lambda: any(s.step > 3 for s in states), START_S, "learning steps")
        running = probe.snapshot(KEYS.controller_state)[-1]
        _kill(base)
        probe.wait(lambda: states[-1].paused, 5.0, "the controller to pause")
        paused = probe.snapshot(KEYS.controller_state)[-1]
        assert "sim-base" in paused.reason or "no fresh" in paused.reason
        # The pause's zero command carries the paused state's tick. Samples of one key come
        # in order, but not against another key's: commands sent before the pause may still
        # be on their way when the state is seen, so wait for the zero command itself.
        probe.wait(lambda: any(c.tick == paused.tick and c.linear == c.angular == 0.0
                               for c in commands), 5.0, "the pause's zero command")
        reported = len(probe.snapshot(KEYS.status("controller")))
        probe.wait(  # a while paused: the controller's status (once a second) says so
            lambda: any(s.state.startswith("paused") for s in status[reported:]),
            5.0,
            "the paused status",
        )
        while_paused = [c for c in probe.snapshot(KEYS.cmd_vel) if c.tick >= paused.tick]

        processes.start(*node_args("sim-base", base_ep))
        probe.wait(
            lambda: not states[-1].paused and states[-1].episode > running.episode,
            START_S,
            "the controller to resume with a new episode",
        )
        resumed_at = len(probe.snapshot(KEYS.cmd_vel))
        probe.wait(lambda: len(commands) > resumed_at + 20, 10.0, "commands to the new base")
    # the last command before the new base is the pause's zero: nothing moved the robot after
    assert while_paused[-1].linear == while_paused[-1].angular == 0.0, while_paused
    assert all(c.linear == c.angular == 0.0 for c in while_paused if c.tick > paused.tick)
    interrupted = msgspec.json.decode(records.read_bytes().split(b"\n")[0], type=EpisodeRecord)
    assert (interrupted.episode, interrupted.outcome) == (running.episode, "interrupted")


def test_base_stops_on_estop_and_by_its_deadman_when_the_controller_dies(
    processes: ProcessGroup,
) -> None:
    # What stops the base is asserted (its status names the deadman), not how fast in wall
    # time, which a loaded machine stretches; the deadman's timing is tested with explicit
    # times in test_drivers_safety.
    base_ep = loopback(free_port())
    realtime = ("--mode", "realtime")
    processes.start(*node_args("sim-base", base_ep, *realtime, "--deadman", str(DEADMAN_S)))
    controller = processes.start(*node_args("controller", base_ep, *realtime))
    with Probe([base_ep]) as probe:
        odometry = probe.watch(KEYS.odom, Odometry)
        status = probe.watch(KEYS.status("sim-base"), NodeStatus)
        probe.wait(lambda: any(o.angular != 0.0 for o in odometry), START_S, "the base to move")

        def moving_since(index: int) -> bool:
            return any(o.linear != 0.0 or o.angular != 0.0 for o in odometry[index:])

        def stopped_since(index: int) -> bool:
            return any(o.linear == o.angular == 0.0 for o in odometry[index:])

        probe.put(KEYS.estop, encode(EStop(engaged=True, reason="test")))
        probe.wait(lambda: stopped_since(len(odometry) - 1), 5.0, "the e-stop to halt the base")
        held = len(probe.snapshot(KEYS.odom))
        probe.wait(lambda: len(odometry) > held + 5, 5.0, "odometry while e-stopped")
        assert not moving_since(held)  # the controller still commands: the e-stop wins
        probe.put(KEYS.estop, encode(EStop(engaged=False)))
        probe.wait(lambda: moving_since(held), 5.0, "the base to move after the release")

        _kill(controller)
        seen = len(probe.snapshot(KEYS.odom))
        probe.wait(lambda: stopped_since(seen), 5.0, "the base to stop")
        stopped = len(probe.snapshot(KEYS.odom))
        reported = len(probe.snapshot(KEYS.status("sim-base")))
        deadman = f"halted: no command for {DEADMAN_S:g} s (deadman)"
        probe.wait(lambda: any(s.state.endswith(deadman) for s in status[reported:]), 5.0,
                   "the base's status naming its deadman")
        probe.wait(lambda: len(odometry) > stopped + 5, 5.0, "more odometry")
    still = odometry[stopped:]
    assert all((o.x, o.y, o.theta) == (still[0].x, still[0].y, still[0].theta) for o in still)


def _examples(stamp: float) -> dict[type[Message], Message]:
    """A valid message of each subscribed type, to corrupt."""
    parts = _parts(stamp)
    return {
        **parts,
        SimFrame: SimFrame(tick=0, odom=parts[Odometry], sonar=parts[SonarScan],
                           blobs=parts[BlobList], truth=parts[SimTruth]),
    }


def _parts(stamp: float) -> dict[type[Message], Message]:
    """A valid message of each subscribed type but the lockstep frame."""
    return {
        CmdVel: CmdVel(linear=0.3, angular=0.5, tick=1, stamp=stamp),
        EStop: EStop(engaged=False),
        EpisodeRequest: EpisodeRequest(episode=1, reason="start"),
        Odometry: Odometry(x=1.0, y=1.0, theta=0.0, linear=0.2, angular=0.0, stamp=stamp),
        SonarScan: SonarScan(
            ranges=[1.0] * 16, ages=[0.0] * 16, valid=[True] * 16, max_range=5.0, stamp=stamp
        ),
        BlobList: BlobList(blobs=[], stamp=stamp),
        SimTruth: SimTruth(
            episode=0, tick=0, box_in_goal=True, robot_x=1.0, robot_y=1.0, robot_theta=0.0,
            box_x=2.0, box_y=2.0, box_theta=0.0, stamp=stamp,
        ),
    }


def _garbage(example: Message, rng: np.random.Generator) -> list[bytes]:
    """Payloads that must all be refused where ``example``'s type is expected."""
    raw = msgspec.msgpack.encode
    fields = example.__struct_fields__
    floats = [f for f in fields if isinstance(getattr(example, f), float)]
    lists = [f for f in fields if isinstance(getattr(example, f), list)]
    bad = [
        rng.bytes(64),
        b"",
        raw(EStop(engaged=True) if not isinstance(example, EStop) else CmdVel(0.0, 0.0)),
        raw({"type": type(example).__name__}),  # fields missing
        b"\x00" * 200_000,  # larger than any node accepts
        raw({**msgspec.structs.asdict(example), "type": type(example).__name__, "x2": 1}),
    ]
    bad += [raw(msgspec.structs.replace(example, **{f: v})) for f in floats
            for v in (math.nan, math.inf)]
    bad += [raw(msgspec.structs.replace(example, **{f: [0.0] * 1000})) for f in lists]
    for name in fields:  # a non-finite number inside a nested message (a frame's parts)
        part = getattr(example, name)
        inner = [f for f in getattr(part, "__struct_fields__", ())
                 if isinstance(getattr(part, f), float)]
        if isinstance(part, Message) and inner:
            broken = msgspec.structs.replace(part, **{inner[0]: math.nan})
            bad.append(raw(msgspec.structs.replace(example, **{name: broken})))
    return bad


def test_garbage_on_every_subscribed_key_is_counted_and_never_acted_on(
    processes: ProcessGroup,
) -> None:
    base_ep, ctl_ep, lock_ep = (loopback(free_port()) for _ in range(3))
    realtime = ("--mode", "realtime")
    base = processes.start(*node_args("sim-base", base_ep, *realtime))
    # controllers of other robots: they see only the garbage, never this base; the lockstep
    # one takes the simulator's frames, the real-time one each interface
    other, lockstep = Keys("other"), Keys("other-lockstep")
    controller = processes.start(
        *node_args("controller", base_ep, "--robot", other.robot, "--listen", ctl_ep, *realtime)
    )
    lockstep_controller = processes.start(
        *node_args("controller", base_ep, "--robot", lockstep.robot, "--listen", lock_ep)
    )
    rng = np.random.default_rng(3)
    examples = _examples(stamp=1.0)
    targets = {
        KEYS.cmd_vel: examples[CmdVel],
        KEYS.estop: examples[EStop],
        other.odom: examples[Odometry],
        other.sonar_ranges: examples[SonarScan],
        other.camera_blobs: examples[BlobList],
        other.sim_truth: examples[SimTruth],
        lockstep.sim_frame: examples[SimFrame],
    }
    with Probe([base_ep, ctl_ep, lock_ep]) as probe:
        odometry = probe.watch(KEYS.odom, Odometry)
        commands = probe.watch(other.cmd_vel, CmdVel)
        lockstep_commands = probe.watch(lockstep.cmd_vel, CmdVel)
        base_status = probe.watch(KEYS.status("sim-base"), NodeStatus)
        ctl_status = probe.watch(other.status("controller"), NodeStatus)
        lock_status = probe.watch(lockstep.status("controller"), NodeStatus)
        probe.wait(lambda: bool(odometry) and bool(ctl_status) and bool(lock_status), START_S,
                   "every node up")
        sent: dict[str, int] = {}
        for key, example in targets.items():
            for payload in _garbage(example, rng):
                probe.put(key, payload)
                sent[key] = sent.get(key, 0) + 1
        for payload in _garbage(examples[EpisodeRequest], rng):
            probe.session.get(KEYS.sim_reset, payload=payload, timeout=1.0)
            sent[KEYS.sim_reset] = sent.get(KEYS.sim_reset, 0) + 1

        def counted(status: list[NodeStatus], keys: list[str]) -> bool:
            return bool(status) and all(status[-1].dropped.get(k, 0) >= sent[k] for k in keys)

        base_keys = [KEYS.cmd_vel, KEYS.estop, KEYS.sim_reset]
        ctl_keys = [k for k in targets if k.startswith(f"{other.root}/")]
        probe.wait(lambda: counted(base_status, base_keys), 10.0, "the base's drop counts")
        probe.wait(lambda: counted(ctl_status, ctl_keys), 10.0, "the controller's drop counts")
        probe.wait(lambda: counted(lock_status, [lockstep.sim_frame]), 10.0,
                   "the lockstep controller's drop counts")
        seen = len(probe.snapshot(KEYS.odom))
        probe.wait(lambda: len(odometry) > seen + 3, 5.0, "the base to keep ticking")
    assert base.poll() is None and controller.poll() is None
    assert lockstep_controller.poll() is None
    start = odometry[0]
    assert all((o.x, o.y, o.theta, o.linear, o.angular) == (start.x, start.y, start.theta, 0.0, 0.0)
               for o in odometry)
    assert all(c.linear == c.angular == 0.0 for c in commands + lockstep_commands)
