"""Rows of a run log as ROS 2 messages in an MCAP file (``ros2`` profile, CDR).

Topics (frames: ``odom`` the odometry frame, ``base_link`` the robot, ``sonar_NN`` each
sonar, ``camera``, ``box_estimate`` and ``goal_estimate`` the filtered objects, ``task`` the
task frame of SPEC eq. 6: box at the origin, x towards the goal):

- ``/tf_static`` (tf2_msgs/TFMessage, transient local): base_link -> each sonar and the
  camera, when the sonar geometry is known;
- ``/tf`` (tf2_msgs/TFMessage): odom -> base_link every tick; odom -> box_estimate,
  goal_estimate with the estimates, odom -> task at learning steps;
- ``/odom`` (nav_msgs/Odometry) every tick, ``/cmd_vel`` (geometry_msgs/Twist) every tick
  answered;
- ``/sonar/range_NN`` (sensor_msgs/Range, frame ``sonar_NN``): every scan, one per sonar;
- ``/camera/blobs`` (sspql_msgs/BlobArray, frame ``camera``): every camera frame;
- ``/estimate/box``, ``/estimate/goal`` (geometry_msgs/PoseWithCovarianceStamped): when the
  filters are read (every 0.5 s of run time and at learning steps);
- ``/task/subtask`` (std_msgs/String, transient local) when it changes; ``/task/state``
  (sspql_msgs/TaskState) at learning steps; ``/task/episodes`` (sspql_msgs/TaskEpisode) at
  whole-task episode ends;
- ``/learning/transition`` (sspql_msgs/Transition), ``/learning/values``
  (sspql_msgs/ActionValues), ``/learning/plan`` (nav_msgs/Path, frame ``task``) and
  ``/learning/plan/info`` (sspql_msgs/Plan) at learning steps; ``/learning/episodes``
  (sspql_msgs/SubtaskEpisode) at sub-task episode ends; ``/learning/q_table/<subtask>``
  (std_msgs/Float64MultiArray, state x action) and ``/learning/graph/<subtask>``
  (sspql_msgs/Graph) at a learned sub-task's episode ends.

Every message's log time is the run time of its row (simulated time in lockstep, the
controller's clock on the robot); headers carry the samples' own stamps. A sonar reading
follows REP 117: a valid reading at the sonar's maximum range (nothing seen) is ``+inf``, an
invalid (stale) one ``nan``. Odometry carries no covariance (zeros: unknown).
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from controller.recorder import ACTION_NAMES
from controller.ros2.cdr import ENCAPSULATION, CdrWriter, nanoseconds
from controller.ros2.msgdefs import full_text
from controller.runlog import (
    AnyRow,
    Estimates,
    Geometry,
    Model,
    Moments,
    Plan,
    Result,
    Start,
    Step,
    SubtaskChange,
    SubtaskEnd,
    TaskFrame,
    TaskState,
    Tick,
    Values,
)
from controller.task.discretiser import N_HEADINGS, N_SECTORS
from interfaces.messages import BlobList, CmdVel, Odometry, SonarScan

ODOM, BASE, CAMERA, TASK = "odom", "base_link", "camera", "task"
"""Frame ids."""

CHUNK_BYTES = 1024 * 1024
"""Uncompressed bytes per MCAP chunk (about 1,700 ticks): what the writer holds in memory;
its index grows by one small entry per chunk."""

LIBRARY = "sspql export mcap"

_QOS = """- history: 1
  depth: {depth}
  reliability: 1
  durability: {durability}
  deadline:
    sec: 2147483647
    nsec: 4294967295
  lifespan:
    sec: 2147483647
    nsec: 4294967295
  liveliness: 1
  liveliness_lease_duration:
    sec: 2147483647
    nsec: 4294967295
  avoid_ros_namespace_conventions: false
"""
"""The QoS profile rosbag2 reads from a channel (``offered_qos_profiles``): reliable; keep
last; volatile (2), or transient local (1) for the latched topics."""

LATCHED = frozenset({"/tf_static", "/task/subtask"})
"""Topics a late subscriber should still get the last message of (transient local)."""



@functools.cache
def range_layout(frame_id: str) -> struct.Struct:
    """The whole ``sensor_msgs/Range`` with a ``frame_id`` of this length in one pack (the
    sonars' ranges are most of a run's messages): encapsulation, stamp (sec, nanosec), the
    frame id (length, bytes, NUL), radiation type, padding to 4, then field of view, minimum
    and maximum range and range (float32, m)."""
    size = len(frame_id.encode()) + 1
    pad = -(4 + 4 + 4 + size + 1) % 4
    return struct.Struct(f"<4siII{size}sB{pad}x4f")


def sonar_frame(index: int) -> str:
    """Frame id of sonar ``index``."""
    return f"sonar_{index:02d}"


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` (rad) about +z."""
    return (0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta))


def sonar_reading(scan: SonarScan, index: int) -> float:
    """A sonar's range as ``sensor_msgs/Range`` says it (REP 117): the range (m), ``+inf``
    when it saw nothing within its maximum range, ``nan`` when its reading is stale."""
    if not scan.valid[index]:
        return math.nan
    value = scan.ranges[index]
    return math.inf if value >= scan.max_range else value


def covariance_6x6(var_x: float, cov_xy: float, var_y: float) -> np.ndarray:
    """A pose covariance (x, y, z, roll, pitch, yaw; row major) with the position's 2x2
    block known and everything else zero (unknown)."""
    full = np.zeros(36)
    full[[0, 1, 6, 7]] = (var_x, cov_xy, cov_xy, var_y)
    return full


@dataclass
class Counts:
    """Messages written per topic."""

    messages: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return sum(self.messages.values())


class McapExporter:
    """Writes ROS 2 messages for each row given to :meth:`add`; :meth:`finish` closes the
    file's summary. Holds one chunk in memory, whatever the run's length."""

    def __init__(self, output: IO[bytes]) -> None:
        self._writer = Writer(output, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts = Counts()
        self._geometry: Geometry | None = None
        self._subtask = ""
        self._step: Step | None = None
        self._handlers: dict[type[Any], Any] = {
            Start: self._start, Geometry: self._geometry_row, Tick: self._tick,
            Estimates: self._estimates, SubtaskChange: self._subtask_change, Step: self._step_row,
            TaskState: self._task_state, TaskFrame: self._task_frame, Values: self._values,
            Plan: self._plan, SubtaskEnd: self._subtask_end, Model: self._model,
            Result: self._result,
        }

    def add(self, row: AnyRow) -> None:
        """Write the messages of one row (rows with nothing to show, e.g. the end, write none)."""
        handler = self._handlers.get(type(row))
        if handler is not None:
            handler(row)

    def finish(self) -> None:
        """Write the last chunk and the summary (indexes, statistics)."""
        self._writer.finish()

    # -- plumbing --

    def _write(self, topic: str, type_name: str, ns: int, message: CdrWriter | bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._channel(topic, type_name)
        data = message.finish() if isinstance(message, CdrWriter) else message
        self._writer.add_message(channel, log_time=ns, publish_time=ns, data=data,
                                 sequence=self.counts.messages.get(topic, 0))
        self.counts.messages[topic] = self.counts.messages.get(topic, 0) + 1

    def _channel(self, topic: str, type_name: str) -> int:
        schema = self._schemas.get(type_name)
        if schema is None:
            package, name = type_name.split("/")
            schema = self._schemas[type_name] = self._writer.register_schema(
                f"{package}/msg/{name}", SchemaEncoding.ROS2, full_text(type_name).encode())
        qos = _QOS.format(depth=1 if topic in LATCHED else 10,
                          durability=1 if topic in LATCHED else 2)
        return self._writer.register_channel(
            topic, MessageEncoding.CDR, schema, metadata={"offered_qos_profiles": qos})

    def _transforms(self, ns: int, topic: str,
                    transforms: list[tuple[int, str, str, float, float, float]]) -> None:
        """A TFMessage of (stamp ns, parent, child, x, y, yaw) planar transforms."""
        cdr = CdrWriter()
        cdr.uint32(len(transforms))
        for stamp, parent, child, x, y, yaw in transforms:
            cdr.header(stamp, parent)
            cdr.string(child)
            cdr.float64s((x, y, 0.0, *yaw_quaternion(yaw)))
        self._write(topic, "tf2_msgs/TFMessage", ns, cdr)

    @staticmethod
    def _pose(cdr: CdrWriter, x: float, y: float, yaw: float) -> None:
        cdr.float64s((x, y, 0.0, *yaw_quaternion(yaw)))

    # -- rows --

    def _start(self, row: Start) -> None:
        self._writer.add_metadata("sspql", {"runlog_version": str(row.version),
                                            "wall_clock_at_start": repr(row.wall_clock)})

    def _geometry_row(self, row: Geometry) -> None:
        self._geometry = row
        ns = nanoseconds(row.at.sim_time)
        radius = row.mount_radius
        transforms = [(ns, BASE, sonar_frame(i), radius * math.cos(a), radius * math.sin(a), a)
                      for i, a in enumerate(row.sonar.angles)]
        transforms.append((ns, BASE, CAMERA, 0.0, 0.0, 0.0))
        self._transforms(ns, "/tf_static", transforms)

    def _tick(self, row: Tick) -> None:
        ns = nanoseconds(row.at.sim_time)
        odom = row.odom
        stamp = nanoseconds(odom.stamp)
        self._transforms(ns, "/tf", [(stamp, ODOM, BASE, odom.x, odom.y, odom.theta)])
        self._odometry(ns, odom)
        if row.command is not None:
            self._command(ns, row.command)
        if row.scan is not None:
            self._ranges(ns, row.scan)
        if row.blobs is not None:
            self._blobs(ns, row.blobs)

    def _odometry(self, ns: int, odom: Odometry) -> None:
        cdr = CdrWriter()
        cdr.header(nanoseconds(odom.stamp), ODOM)
        cdr.string(BASE)
        self._pose(cdr, odom.x, odom.y, odom.theta)
        cdr.float64s(np.zeros(36))
        cdr.float64s((odom.linear, 0.0, 0.0, 0.0, 0.0, odom.angular))
        cdr.float64s(np.zeros(36))
        self._write("/odom", "nav_msgs/Odometry", ns, cdr)

    def _command(self, ns: int, command: CmdVel) -> None:
        cdr = CdrWriter()
        cdr.float64s((command.linear, 0.0, 0.0, 0.0, 0.0, command.angular))
        self._write("/cmd_vel", "geometry_msgs/Twist", ns, cdr)

    def _ranges(self, ns: int, scan: SonarScan) -> None:
        geometry = self._geometry.sonar if self._geometry is not None else None
        fov = geometry.beam_width if geometry is not None else 0.0
        min_range = geometry.min_range if geometry is not None else 0.0
        sec, nanosec = divmod(nanoseconds(scan.stamp), 1_000_000_000)
        for index in range(len(scan.ranges)):
            frame = sonar_frame(index)
            data = range_layout(frame).pack(
                ENCAPSULATION, sec, nanosec, len(frame) + 1, frame.encode(), 0,  # ULTRASOUND
                fov, min_range, scan.max_range, sonar_reading(scan, index))
            self._write(f"/sonar/range_{index:02d}", "sensor_msgs/Range", ns, data)

    def _blobs(self, ns: int, blobs: BlobList) -> None:
        cdr = CdrWriter()
        cdr.header(nanoseconds(blobs.stamp), CAMERA)
        cdr.uint32(len(blobs.blobs))
        for blob in blobs.blobs:
            cdr.string(blob.colour)
            cdr.float64s((blob.bearing, blob.size, blob.range))
        self._write("/camera/blobs", "sspql_msgs/BlobArray", ns, cdr)

    def _estimates(self, row: Estimates) -> None:
        ns = nanoseconds(row.at.sim_time)
        transforms = []
        for name, estimate in (("box", row.box), ("goal", row.goal)):
            if estimate is not None:
                self._estimate(ns, f"/estimate/{name}", estimate)
                transforms.append((ns, ODOM, f"{name}_estimate", estimate[0], estimate[1], 0.0))
        if transforms:
            self._transforms(ns, "/tf", transforms)

    def _estimate(self, ns: int, topic: str, estimate: Moments) -> None:
        x, y, var_x, cov_xy, var_y = estimate
        cdr = CdrWriter()
        cdr.header(ns, ODOM)
        self._pose(cdr, x, y, 0.0)
        cdr.float64s(covariance_6x6(var_x, cov_xy, var_y))
        self._write(topic, "geometry_msgs/PoseWithCovarianceStamped", ns, cdr)

    def _subtask_change(self, row: SubtaskChange) -> None:
        self._subtask = row.subtask
        cdr = CdrWriter()
        cdr.string(row.subtask)
        self._write("/task/subtask", "std_msgs/String", nanoseconds(row.at.sim_time), cdr)

    def _step_row(self, row: Step) -> None:
        self._step = row
        cdr = CdrWriter()
        ns = nanoseconds(row.at.sim_time)
        cdr.header(ns, "")
        cdr.string(row.subtask)
        cdr.int32(row.s)
        cdr.int32(row.a)
        cdr.string(ACTION_NAMES[row.a])
        cdr.float64s((row.r,))
        cdr.int32(row.s_next)
        cdr.boolean(row.terminated)
        cdr.int64(row.at.step or 0)
        cdr.int64(row.at.episode or 0)
        self._write("/learning/transition", "sspql_msgs/Transition", ns, cdr)

    def _task_state(self, row: TaskState) -> None:
        cell, heading = divmod(row.state, N_HEADINGS)
        ring, sector = divmod(cell, N_SECTORS)
        cdr = CdrWriter()
        ns = nanoseconds(row.at.sim_time)
        cdr.header(ns, TASK)
        cdr.string(self._subtask)
        for value in (row.state, ring, sector, heading):
            cdr.int32(value)
        cdr.float64s((row.x, row.y, row.theta))
        cdr.int64(row.at.step or 0)
        cdr.int64(row.at.episode or 0)
        self._write("/task/state", "sspql_msgs/TaskState", ns, cdr)

    def _task_frame(self, row: TaskFrame) -> None:
        ns = nanoseconds(row.at.sim_time)
        (bx, by), (gx, gy) = row.box, row.goal
        self._transforms(ns, "/tf", [(ns, ODOM, TASK, bx, by, math.atan2(gy - by, gx - bx))])

    def _values(self, row: Values) -> None:
        step = self._step
        cdr = CdrWriter()
        ns = nanoseconds(row.at.sim_time)
        cdr.header(ns, "")
        cdr.string(step.subtask if step is not None else "")
        cdr.int32(step.s_next if step is not None else -1)
        cdr.strings(ACTION_NAMES)
        cdr.float64_sequence(row.q)
        cdr.float64_sequence(row.vssp)
        self._write("/learning/values", "sspql_msgs/ActionValues", ns, cdr)

    def _plan(self, row: Plan) -> None:
        ns = nanoseconds(row.at.sim_time)
        path = CdrWriter()
        path.header(ns, TASK)
        path.uint32(len(row.points))
        for x, y in row.points:
            path.header(ns, TASK)
            self._pose(path, x, y, 0.0)
        self._write("/learning/plan", "nav_msgs/Path", ns, path)
        info = CdrWriter()
        info.header(ns, TASK)
        info.int32_sequence(row.states)
        info.float64s((row.value, row.cost))
        self._write("/learning/plan/info", "sspql_msgs/Plan", ns, info)

    def _subtask_end(self, row: SubtaskEnd) -> None:
        ns = nanoseconds(row.at.sim_time)
        cdr = CdrWriter()
        cdr.header(ns, "")
        cdr.string(row.subtask)
        cdr.int64(row.at.episode or 0)
        cdr.int32(row.steps)
        cdr.int32(row.ticks)
        cdr.string(row.outcome)
        cdr.boolean(row.learned)
        self._write("/learning/episodes", "sspql_msgs/SubtaskEpisode", ns, cdr)

    def _model(self, row: Model) -> None:
        ns = nanoseconds(row.at.sim_time)
        table = np.asarray(row.q_table, dtype=np.float64).reshape(len(row.q_table), -1)
        states, actions = table.shape
        q = CdrWriter()
        q.uint32(2)
        for label, size, stride in (("state", states, states * actions), ("action", actions,
                                                                          actions)):
            q.string(label)
            q.uint32(size)
            q.uint32(stride)
        q.uint32(0)  # data_offset
        q.float64_sequence(table.ravel())
        self._write(f"/learning/q_table/{row.subtask}", "std_msgs/Float64MultiArray", ns, q)
        edges = np.unique(np.stack([np.asarray(row.state, dtype=np.int64),
                                    np.asarray(row.next_state, dtype=np.int64)], axis=1)
                          .reshape(-1, 2), axis=0)
        edges = edges[edges[:, 0] != edges[:, 1]]
        graph = CdrWriter()
        graph.header(ns, "")
        graph.string(row.subtask)
        graph.int32_sequence(edges[:, 0])
        graph.int32_sequence(edges[:, 1])
        self._write(f"/learning/graph/{row.subtask}", "sspql_msgs/Graph", ns, graph)

    def _result(self, row: Result) -> None:
        record = row.record
        ns = nanoseconds(row.at.sim_time)
        cdr = CdrWriter()
        cdr.header(ns, "")
        cdr.int64(record.episode)
        cdr.string(record.scenario)
        cdr.string(record.outcome)
        cdr.boolean(record.success)
        cdr.strings(list(record.steps))
        cdr.int32_sequence(list(record.steps.values()))
        cdr.strings(list(record.ticks))
        cdr.int32_sequence(list(record.ticks.values()))
        cdr.float64s((record.wall_s,))
        self._write("/task/episodes", "sspql_msgs/TaskEpisode", ns, cdr)
