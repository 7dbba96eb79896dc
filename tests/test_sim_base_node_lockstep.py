"""The lockstep base's frames: each tick goes out once as a ``SimFrame`` (what a lockstep
controller answers) and on each interface's own key, the same samples in both."""

from __future__ import annotations

from typing import Any

from support.nodes import KEYS, Probe, node_args
from support.processes import ProcessGroup

from interfaces.codec import encode
from interfaces.messages import BlobList, CmdVel, Message, Odometry, SimFrame, SimTruth, SonarScan
from interfaces.session import loopback
from runtime.processes import free_port

START_S = 30.0
"""Deadline for the base to start and be seen (imports take seconds on a loaded machine)."""

INTERFACES: dict[str, tuple[str, type[Message]]] = {
    "odom": (KEYS.odom, Odometry),
    "sonar": (KEYS.sonar_ranges, SonarScan),
    "blobs": (KEYS.camera_blobs, BlobList),
    "truth": (KEYS.sim_truth, SimTruth),
}
"""The frame's parts: field name -> the key and type each is also published on."""


def _of_tick(samples: list[Any], tick: int) -> list[Any]:
    return [sample for sample in samples if sample.tick == tick]


def test_lockstep_base_sends_a_tick_as_one_frame_and_on_each_interface(
    processes: ProcessGroup,
) -> None:
    endpoint = loopback(free_port())
    processes.start(*node_args("sim-base", endpoint))  # lockstep: one tick per command
    with Probe([endpoint]) as probe:
        probe.watch(KEYS.sim_frame, SimFrame)
        for key, kind in INTERFACES.values():
            probe.watch(key, kind)
        keys = [KEYS.sim_frame, *(key for key, _ in INTERFACES.values())]
        probe.wait(lambda: bool(probe.snapshot(KEYS.sim_frame)), START_S, "a (resent) frame")
        answered = probe.snapshot(KEYS.sim_frame)[-1].tick
        probe.put(KEYS.cmd_vel, encode(CmdVel(linear=0.2, angular=0.0, tick=answered)))
        tick = answered + 1  # published after every subscription above was declared
        probe.wait(
            lambda: all(_of_tick(probe.snapshot(key), tick) for key in keys),
            5.0,
            "the next tick on the frame's key and on every interface's",
        )
        frame = _of_tick(probe.snapshot(KEYS.sim_frame), tick)[0]
        for name, (key, _) in INTERFACES.items():
            # the first of the tick on each key: one publication (resends refresh odometry)
            assert getattr(frame, name) == _of_tick(probe.snapshot(key), tick)[0], name
    assert frame.tick == tick


def test_lockstep_base_scans_the_sonars_only_for_ticks_a_command_asked_them_for(
    processes: ProcessGroup,
) -> None:
    endpoint = loopback(free_port())
    processes.start(*node_args("sim-base", endpoint))
    with Probe([endpoint]) as probe:
        probe.watch(KEYS.sim_frame, SimFrame)
        probe.watch(KEYS.sonar_ranges, SonarScan)
        probe.watch(KEYS.odom, Odometry)
        probe.wait(lambda: bool(probe.snapshot(KEYS.sim_frame)), START_S, "a (resent) frame")
        first = probe.snapshot(KEYS.sim_frame)[-1]
        assert first.sonar is not None  # before any command: what the task reads is unknown
        tick = first.tick
        for scan_next in (False, True, False):
            probe.put(KEYS.cmd_vel, encode(CmdVel(0.1, 0.0, tick=tick, scan_next=scan_next)))
            tick += 1
            # A tick's odometry is published after its frame and its sonar scan (if any):
            # once it is here, so is the scan.
            probe.wait(
                lambda t=tick: all(_of_tick(probe.snapshot(key), t)
                                   for key in (KEYS.sim_frame, KEYS.odom)),
                5.0,
                f"the frame and the odometry of tick {tick}",
            )
            frame = _of_tick(probe.snapshot(KEYS.sim_frame), tick)[0]
            assert (frame.sonar is not None) == scan_next, tick
            assert frame.odom.tick == frame.blobs.tick == frame.truth.tick == tick
        scanned = {scan.tick for scan in probe.snapshot(KEYS.sonar_ranges)}
    assert tick - 1 in scanned and tick not in scanned and tick - 2 not in scanned
