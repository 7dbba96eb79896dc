"""Recorders in a process of their own: every call the node makes reaches the recorder there,
in order and unchanged, closing waits for the last one, and a failing recorder process never
blocks the node. The clients of the controller's and the base's recorders send what the
recorders themselves would have been given."""

from __future__ import annotations

import functools
import json
import logging
import pickle
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from controller.recorder import ControllerRecorder, ControllerRecorderClient
from controller.results import EpisodeRecord
from controller.task import Discretiser
from interfaces.messages import (
    Blob,
    BlobList,
    CmdVel,
    EpisodeStart,
    Odometry,
    SonarGeometry,
    SonarScan,
)
from runtime.recording.process import RecorderProcess, RecordingSpec, RemoteRecording
from runtime.recording.stream import Recording, Stamp
from sim.recorder import SimRecorder, SimRecorderClient
from sim.world import Pose


class CallLog:
    """A recorder writing each call it gets as a JSON line (built in the recorder process)."""

    def __init__(self, recording: Recording, path: str) -> None:
        self._out = Path(path).open("w")  # noqa: SIM115 - closed with the recording's end
        self._recording = recording

    def note(self, *args: Any, **kwargs: Any) -> None:
        self._out.write(json.dumps([list(args), kwargs]) + "\n")
        self._out.flush()


def failing(recording: Recording) -> CallLog:
    raise RuntimeError("this recorder cannot be built")


OFF = RecordingSpec("sspql-test", "r1", "off")


def test_every_call_is_replayed_in_order_and_close_waits_for_the_last(tmp_path: Path) -> None:
    path = tmp_path / "calls.jsonl"
    process = RecorderProcess(OFF, functools.partial(CallLog, path=str(path)))
    for index in range(1000):
        process.call("note", index, Stamp(0.1 * index, index, 0), flag=index % 2 == 0)
    process.close()
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert lines == [[[i, [0.1 * i, i, 0]], {"flag": i % 2 == 0}] for i in range(1000)]
    assert process.cpu_s > 0.0


def test_a_failing_recorder_process_never_blocks_the_node(
    caplog: pytest.LogCaptureFixture,
) -> None:
    process = RecorderProcess(OFF, failing)
    with caplog.at_level(logging.WARNING):
        for index in range(200_000):  # far more than a pipe holds: the node never waits
            process.call("note", index)
        process.close()
    assert process.failed
    assert "recorder process failed" in caplog.text


def test_an_off_recording_starts_no_process() -> None:
    with RemoteRecording(OFF) as recording:
        assert not recording.enabled
        with pytest.raises(RuntimeError, match="recording is off"):
            recording.start(functools.partial(CallLog, path="unused"))


class Replay:
    """A recorder process stand-in: each call is pickled (as the forwarder does), then run
    on ``recorder`` in this process."""

    def __init__(self, recorder: Any) -> None:
        self.recorder = recorder

    def call(self, method: str, *args: Any, **kwargs: Any) -> None:
        args, kwargs = pickle.loads(pickle.dumps((args, kwargs)))
        getattr(self.recorder, method)(*args, **kwargs)


class Spy:
    """What a recorder method was called with, by name."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []

    def __getattr__(self, name: str) -> Any:
        return lambda *args, **kwargs: self.calls.append((name, args, kwargs))


def test_the_controller_client_gives_the_recorder_exactly_what_it_was_given() -> None:
    recorder = ControllerRecorder(Recording(), Discretiser())
    spy = Spy()
    recorder.tick = spy.tick  # type: ignore[method-assign]
    recorder.estimate_moments = spy.estimate_moments  # type: ignore[method-assign]
    client = ControllerRecorderClient(Replay(recorder))  # type: ignore[arg-type]
    at = Stamp(1.5, 7, 2)
    odom = Odometry(x=1.0, y=2.0, theta=0.5, linear=0.1, angular=-0.2, stamp=1.5, tick=15)
    scan = SonarScan(ranges=[2.5] * 16, ages=[0.0] * 16, valid=[True] * 15 + [False],
                     max_range=5.0, stamp=1.5, tick=15)
    blobs = BlobList(blobs=[Blob(colour="goal", bearing=0.1, size=0.2, range=1.5)], stamp=1.5,
                     tick=15)
    command = CmdVel(linear=0.2, angular=0.0, tick=15, stamp=1.5, scan_next=False)
    client.tick(at, odom, scan, blobs, command)
    client.tick(at, odom, None, None, None)
    assert spy.calls == [("tick", (at, odom, scan, blobs, command), {}),
                         ("tick", (at, odom, None, None, None), {})]
    assert all(type(arg) is type(expected) for arg, expected in
               zip(spy.calls[0][1], (at, odom, scan, blobs, command), strict=True))

    class Estimate:
        x, y, covariance = 1.0, 2.0, np.array([[0.1, 0.01], [0.01, 0.2]])

    estimate = Estimate()
    client.estimates(at, estimate, None)
    estimate.x = 9.0  # read when the call was made, not when it is sent
    assert spy.calls[-1] == ("estimate_moments", (at, (1.0, 2.0, 0.1, 0.01, 0.2), None), {})


def test_the_controller_client_copies_what_may_change_and_passes_the_rest() -> None:
    spy = Spy()
    client = ControllerRecorderClient(Replay(spy))  # type: ignore[arg-type]
    at = Stamp(2.0, 3, 1)
    q = np.zeros((4, 6))
    client.model(at, "approach", [1, 2], [2, 3], q)
    q[0, 0] = 5.0  # the live Q table learns on: the recorder draws the one of the call
    name, args, _ = spy.calls[-1]
    assert name == "model" and args[4][0, 0] == 0.0
    geometry = SonarGeometry(angles=[0.0, 1.0], beam_width=0.2, min_range=0.1, max_range=5.0)
    record = EpisodeRecord(episode=1, scenario="a", outcome="in goal", success=True,
                           steps={"approach": 3}, ticks={"search": 10}, wall_s=1.0)
    client.subtask(at, "push")
    client.subtask(at, "push")  # called every tick: sent when it changes
    client.geometry(at, geometry)
    client.result(at, record)
    client.episode_end(at, "turn", 4, 40, "goal", learned=True)
    assert [call[0] for call in spy.calls[1:]] == ["subtask", "geometry", "result", "episode_end"]
    assert spy.calls[-1] == ("episode_end", (at, "turn", 4, 40, "goal"), {"learned": True})
    assert spy.calls[-2][1] == (at, record) and spy.calls[-3][1] == (at, geometry)


def test_the_base_client_sends_the_poses_of_the_tick() -> None:
    spy = Spy()
    client = SimRecorderClient(Replay(spy))  # type: ignore[arg-type]
    start = EpisodeStart(episode=1, scenario="b", tick=30, previous_box_in_goal=True, stamp=3.0)
    client.on_episode(start)
    client.on_tick(3.0, Pose(1.0, 2.0, 0.5), Pose(3.0, 3.5, 0.1), (4.0, 4.0))
    assert spy.calls == [("on_episode", (start,), {}),
                         ("on_tick", (3.0, Pose(1.0, 2.0, 0.5), Pose(3.0, 3.5, 0.1), (4.0, 4.0)),
                          {})]
    recorder = SimRecorder(Recording())  # and the recorder takes them as they come
    for method, args, kwargs in spy.calls:
        getattr(recorder, method)(*args, **kwargs)


def test_episode_records_pickle_unchanged() -> None:
    record = EpisodeRecord(episode=1, scenario="a", outcome="in goal", success=True,
                           steps={"approach": 3}, ticks={"search": 10}, wall_s=1.0)
    assert msgspec.structs.asdict(pickle.loads(pickle.dumps(record))) == msgspec.structs.asdict(
        record)
