"""A run as ROS 2 messages in MCAP, read back by readers we did not write (rosbags,
mcap-ros2-support) and checked against what the run did.

The run is the in-process lockstep loop of ``bench.recording_overhead`` (the real world,
sensors, task and SSPQL agents; short sub-task step limits so sub-task episodes end in a few
thousand ticks), writing its run log through the same recording hook as the controller node; the
end-to-end ``sspql sim --mcap`` run is in ``test_sim_launch_mcap``.
"""

from __future__ import annotations

import math
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from support.mcap import read_mcap

from bench.recording_overhead import LockstepRun, lockstep_run
from controller.recorder import ACTION_NAMES
from controller.ros2.convert import McapExporter, sonar_frame, sonar_reading
from controller.ros2.export import export_mcap, mcap_main
from controller.ros2.msgdefs import DEFINITIONS, full_text
from controller.runlog import (
    RUNLOG_FILE,
    AnyRow,
    Estimates,
    Geometry,
    Model,
    Plan,
    RunLogWriter,
    Tick,
    Values,
    read_rows,
)
from controller.task import TaskConfig
from interfaces.messages import N_SONARS, SonarScan
from runtime.recording.sinks import init
from runtime.recording.stream import Stamp

TASK_EPISODES = 3
TICKS_PER_EPISODE = 700
TICKS = TASK_EPISODES * TICKS_PER_EPISODE
LIMITS = TaskConfig(approach_max_steps=12, turn_max_steps=6)
HUMBLE = get_typestore(Stores.ROS2_HUMBLE)


@dataclass
class Exported:
    """The run, its log's rows, the MCAP file and every message in it, by topic."""

    run: LockstepRun
    rows: list[AnyRow]
    runlog: Path
    mcap: Path
    types: dict[str, str]
    messages: dict[str, list[tuple[int, Any]]]
    raw: dict[str, list[bytes]]


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Exported:
    out = tmp_path_factory.mktemp("ros2")
    runlog = out / RUNLOG_FILE
    with RunLogWriter(runlog) as writer:
        run = lockstep_run(init("sspql", "x", "off"), ticks=TICKS,
                           episode_ticks=TICKS_PER_EPISODE, task_config=LIMITS, runlog=writer)
    rows, report = read_rows(runlog)
    assert report.ended and not report.problem()
    mcap = out / "run.mcap"
    export_mcap(runlog, mcap)
    return Exported(run, rows, runlog, mcap, *read_mcap(mcap))


def stamp_ns(message: Any) -> int:
    stamp = message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ticks(exported: Exported) -> list[Tick]:
    return [row for row in exported.rows if isinstance(row, Tick)]


def yaw(q: Any) -> float:
    return 2.0 * math.atan2(q.z, q.w)


# -- what is in the file ---------------------------------------------------------------------


def test_topics_have_the_standard_types(exported: Exported) -> None:
    expected = {
        "/tf_static": "tf2_msgs/msg/TFMessage", "/tf": "tf2_msgs/msg/TFMessage",
        "/odom": "nav_msgs/msg/Odometry", "/cmd_vel": "geometry_msgs/msg/Twist",
        "/camera/blobs": "sspql_msgs/msg/BlobArray",
        "/estimate/box": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/estimate/goal": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/task/subtask": "std_msgs/msg/String", "/task/state": "sspql_msgs/msg/TaskState",
        "/learning/transition": "sspql_msgs/msg/Transition",
        "/learning/values": "sspql_msgs/msg/ActionValues",
        "/learning/plan": "nav_msgs/msg/Path", "/learning/plan/info": "sspql_msgs/msg/Plan",
        "/learning/episodes": "sspql_msgs/msg/SubtaskEpisode",
        "/learning/q_table/approach": "std_msgs/msg/Float64MultiArray",
        "/learning/graph/approach": "sspql_msgs/msg/Graph",
        **{f"/sonar/range_{i:02d}": "sensor_msgs/msg/Range" for i in range(N_SONARS)},
    }
    for topic, msgtype in expected.items():
        assert exported.types.get(topic) == msgtype, topic


def test_every_tick_has_odometry_command_tf_and_one_range_per_sonar(exported: Exported) -> None:
    messages = exported.messages
    assert len(messages["/odom"]) == len(messages["/cmd_vel"]) == TICKS
    for i in range(N_SONARS):
        assert len(messages[f"/sonar/range_{i:02d}"]) == TICKS
    base = [m for _, tf in messages["/tf"] for m in tf.transforms
            if m.child_frame_id == "base_link"]
    assert len(base) == TICKS and all(t.header.frame_id == "odom" for t in base)


def test_odometry_and_commands_are_the_logged_values(exported: Exported) -> None:
    logged = ticks(exported)
    for (log_ns, odom), (_, twist), row in zip(exported.messages["/odom"],
                                               exported.messages["/cmd_vel"], logged,
                                               strict=True):
        assert log_ns == round(row.at.sim_time * 1e9) == stamp_ns(odom)
        pose = odom.pose.pose
        assert (pose.position.x, pose.position.y) == (row.odom.x, row.odom.y)
        assert math.isclose(yaw(pose.orientation), row.odom.theta, abs_tol=1e-12)
        assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) == (
            row.odom.linear, row.odom.angular)
        assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
        assert row.command is not None
        assert (twist.linear.x, twist.angular.z) == (row.command.linear, row.command.angular)


def test_sonar_ranges_are_the_scans(exported: Exported) -> None:
    geometry = next(row for row in exported.rows if isinstance(row, Geometry)).sonar
    logged = ticks(exported)
    for i in range(N_SONARS):
        for (_, message), row in zip(exported.messages[f"/sonar/range_{i:02d}"], logged,
                                     strict=True):
            assert row.scan is not None
            assert message.header.frame_id == sonar_frame(i)
            assert stamp_ns(message) == round(row.scan.stamp * 1e9)
            assert message.max_range == np.float32(row.scan.max_range)
            assert message.field_of_view == np.float32(geometry.beam_width)
            assert message.min_range == np.float32(geometry.min_range)
            expected = sonar_reading(row.scan, i)
            assert message.range == np.float32(expected) or (
                math.isnan(message.range) and math.isnan(expected))


def test_sonar_readings_follow_rep_117() -> None:
    """Nothing seen within range is +inf, a stale reading nan, the rest the range."""
    scan = SonarScan(ranges=[1.5, 5.0, 2.0], ages=[0.0] * 3, valid=[True, True, False],
                     max_range=5.0, stamp=0.0)
    assert sonar_reading(scan, 0) == 1.5
    assert sonar_reading(scan, 1) == math.inf
    assert math.isnan(sonar_reading(scan, 2))


def test_static_frames_place_each_sonar_on_the_ring(exported: Exported) -> None:
    [(_, static)] = exported.messages["/tf_static"]
    geometry = next(row for row in exported.rows if isinstance(row, Geometry))
    frames = {t.child_frame_id: t for t in static.transforms}
    assert set(frames) == {sonar_frame(i) for i in range(N_SONARS)} | {"camera"}
    for i, angle in enumerate(geometry.sonar.angles):
        transform = frames[sonar_frame(i)].transform
        assert math.isclose(transform.translation.x, geometry.mount_radius * math.cos(angle),
                            abs_tol=1e-12)
        assert math.isclose(math.remainder(yaw(transform.rotation) - angle, 2 * math.pi), 0.0,
                            abs_tol=1e-12)


def test_estimates_carry_their_covariance(exported: Exported) -> None:
    logged = [row for row in exported.rows if isinstance(row, Estimates) and row.box]
    box = exported.messages["/estimate/box"]
    assert len(box) == len(logged) > TICKS // 5 - 10
    for (_, message), row in zip(box, logged, strict=True):
        assert row.box is not None
        x, y, var_x, cov_xy, var_y = row.box
        assert (message.pose.pose.position.x, message.pose.pose.position.y) == (x, y)
        covariance = np.asarray(message.pose.covariance).reshape(6, 6)
        assert covariance[:2, :2].tolist() == [[var_x, cov_xy], [cov_xy, var_y]]
    children = {t.child_frame_id for _, tf in exported.messages["/tf"] for t in tf.transforms}
    assert {"box_estimate", "goal_estimate", "task"} <= children


def test_transitions_are_the_learning_steps(exported: Exported) -> None:
    steps = exported.run.steps
    assert len(steps) > 30
    got = [m for _, m in exported.messages["/learning/transition"]]
    assert [(m.subtask, m.state, m.action, m.reward, m.next_state, m.terminated) for m in got] == [
        (str(t.subtask), t.s, t.a, t.r, t.s_next, t.terminated) for t in steps]
    assert [m.step for m in got] == list(range(1, len(steps) + 1))
    assert all(m.action_name == ACTION_NAMES[m.action] for m in got)
    values = [m for _, m in exported.messages["/learning/values"]]
    assert len(values) == len(steps)
    assert [(v.subtask, v.state) for v in values] == [(str(t.subtask), t.s_next) for t in steps]
    logged = [row for row in exported.rows if isinstance(row, Values)]
    for value, row in zip(values, logged, strict=True):
        assert list(value.actions) == ACTION_NAMES
        assert (value.q.tolist(), value.vssp.tolist()) == (row.q, row.vssp)


def test_plans_are_paths_in_the_task_frame(exported: Exported) -> None:
    paths = exported.messages["/learning/plan"]
    infos = exported.messages["/learning/plan/info"]
    assert len(paths) == len(infos) == len(exported.run.steps)
    logged = [row for row in exported.rows if isinstance(row, Plan)]
    for (_, path), (_, info), row in zip(paths, infos, logged, strict=True):
        assert path.header.frame_id == "task"
        assert [(p.pose.position.x, p.pose.position.y) for p in path.poses] == row.points
        assert (info.states.tolist(), info.value) == (row.states, row.value)
        assert info.cost == row.cost or math.isinf(info.cost) and math.isinf(row.cost)


def test_a_plan_is_a_path_through_its_states(tmp_path: Path) -> None:
    """Short runs plan no path yet (nothing reached the goal): a plan row made here."""
    plan = Plan(Stamp(2.5, 7, 1), [200, 201, 189], [(0.1, 0.2), (0.3, -0.4), (0.0, 0.05)],
                0.72, 3.5)
    path = tmp_path / "plan.mcap"
    with path.open("wb") as out:
        exporter = McapExporter(out)
        exporter.add(plan)
        exporter.finish()
    _, messages, _ = read_mcap(path)
    [(log_ns, poses)] = messages["/learning/plan"]
    [(_, info)] = messages["/learning/plan/info"]
    assert log_ns == 2_500_000_000 == stamp_ns(poses)
    assert [(p.pose.position.x, p.pose.position.y) for p in poses.poses] == plan.points
    assert all(p.header.frame_id == "task" for p in poses.poses)
    assert (info.states.tolist(), info.value, info.cost) == (plan.states, 0.72, 3.5)


def test_episode_ends_match_the_run(exported: Exported) -> None:
    ends = [e for e in exported.run.ends if e.outcome != "interrupted"]
    got = [m for _, m in exported.messages["/learning/episodes"]]
    assert [(m.subtask, m.episode, m.steps, m.ticks, m.outcome) for m in got] == [
        (str(e.subtask), e.episode, e.steps, e.ticks, e.outcome) for e in ends]
    approach_ends = [e for e in ends if e.subtask == "approach"]
    tables = exported.messages["/learning/q_table/approach"]
    assert len(tables) == len(approach_ends) > 0
    models = [row for row in exported.rows if isinstance(row, Model)
              and row.subtask == "approach"]
    for (_, table), model in zip(tables, models, strict=True):
        dims = [(d.label, d.size) for d in table.layout.dim]
        assert dims == [("state", 432), ("action", 4)]
        assert np.array_equal(table.data.reshape(432, 4), np.asarray(model.q_table))
    graph = exported.messages["/learning/graph/approach"][-1][1]
    edges = {(s, t) for s, t in zip(models[-1].state, models[-1].next_state, strict=True)
             if s != t}
    assert set(zip(graph.sources.tolist(), graph.targets.tolist(), strict=True)) == edges


def test_log_times_never_go_back(exported: Exported) -> None:
    with AnyReader([exported.mcap]) as reader:
        times = [timestamp for _, timestamp, _ in reader.messages()]
    assert times == sorted(times) and times[-1] == round((TICKS - 1) * 0.1 * 1e9)


# -- the serialisation, against independent ones --------------------------------------------


STANDARD = [name for name in DEFINITIONS if not name.startswith("sspql_msgs/")]


@pytest.mark.parametrize("name", STANDARD)
def test_standard_definitions_are_humbles(name: str) -> None:
    package, short = name.split("/")
    ours = get_types_from_msg(full_text(name), f"{package}/msg/{short}")
    for type_name, (constants, fields) in ours.items():
        theirs_constants, theirs_fields = HUMBLE.fielddefs[type_name]
        assert [c[:2] for c in constants] == [c[:2] for c in theirs_constants], type_name
        assert [f[0] for f in fields] == [f[0] for f in theirs_fields], type_name


def test_every_message_is_byte_for_byte_what_rosbags_serialises(exported: Exported) -> None:
    """Deserialised by rosbags and serialised again by it, each message comes back as the
    same bytes (standard types with Humble's own definitions, ours with their .msg text)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register({k: v for name in DEFINITIONS if name.startswith("sspql_msgs/")
                    for k, v in get_types_from_msg(
                        full_text(name), name.replace("/", "/msg/")).items()})
    for topic, raws in exported.raw.items():
        msgtype = exported.types[topic]
        for data in raws[:50]:
            assert store.serialize_cdr(store.deserialize_cdr(data, msgtype), msgtype) == data, (
                topic)


def test_mcap_ros2_support_reads_it_too(exported: Exported) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seen: dict[str, int] = defaultdict(int)
    with exported.mcap.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages(
                topics=["/cmd_vel", "/task/subtask", "/tf_static"]):
            seen[channel.topic] += 1
            if channel.topic == "/task/subtask":
                assert message.data in {"search", "approach", "turn", "push"}
    assert seen == {"/cmd_vel": TICKS, "/tf_static": 1,
                    "/task/subtask": len(exported.messages["/task/subtask"])}


def test_converts_to_a_rosbag2_folder_that_reads_back(exported: Exported,
                                                      tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with AnyReader([exported.mcap]) as reader, Writer(
            bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        targets = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=reader.typestore)
                   for c in reader.connections}
        for connection, timestamp, data in reader.messages():
            writer.write(targets[connection.id], timestamp, data)
    assert (bag / "metadata.yaml").is_file()
    types, messages, _ = read_mcap(bag)
    assert types == exported.types
    assert {t: len(m) for t, m in messages.items()} == {
        t: len(m) for t, m in exported.messages.items()}
    odom = messages["/odom"][-1][1].pose.pose.position
    assert (odom.x, odom.y) == (ticks(exported)[-1].odom.x, ticks(exported)[-1].odom.y)


# -- bad input -------------------------------------------------------------------------------


def test_damaged_and_half_written_logs_export_what_is_readable(
        exported: Exported, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = bytearray(exported.runlog.read_bytes())
    third = len(data) // 3
    data[third:third + 40] = bytes(40)  # damage in the middle
    run = tmp_path / "run"
    run.mkdir()
    (run / RUNLOG_FILE).write_bytes(data[: 2 * third + 7])  # and cut off mid-row
    assert mcap_main([str(run)]) == 0
    said = [line for line in capsys.readouterr().err.splitlines()
            if "% of the log)" not in line]  # progress, on a slow machine
    assert len(said) == 1
    assert "damaged bytes skipped" in said[0] and "half-written" in said[0]
    _, messages, _ = read_mcap(run / "run.mcap")
    odom = len(messages["/odom"])
    # Rows differ in size (sonar rides only on the ticks the task reads it), so the first two
    # thirds of the bytes hold about, not exactly, two thirds of the ticks.
    assert TICKS // 2 < odom < 3 * TICKS // 4


def test_a_folder_without_a_run_is_one_line(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert mcap_main([str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no run log in" in err
    (tmp_path / RUNLOG_FILE).write_bytes(b"not a run log at all" * 10)
    assert mcap_main([str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no readable rows" in err
    assert not (tmp_path / "run.mcap").exists()


def test_a_run_folder_or_the_log_itself(exported: Exported, tmp_path: Path) -> None:
    copy = tmp_path / "elsewhere.bin"
    shutil.copy(exported.runlog, copy)
    assert mcap_main([str(copy), "--out", str(tmp_path / "x.mcap")]) == 0
    assert (tmp_path / "x.mcap").stat().st_size == exported.mcap.stat().st_size
