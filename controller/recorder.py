"""What the controller records: what it senses, believes, decides and has learned.

:class:`ControllerRecorder` turns plain data (messages, estimates, state ids, arrays) into
Rerun entities; :class:`TaskRecording` feeds it from a running :class:`BoxPushTask` and its
agents (tick, step and episode-end hooks) and keeps the step and episode counters.

Entities (units m and rad; ``world/`` in the odometry frame, which the simulator starts at
the true pose, so it overlays ``world/truth`` until odometry drifts; ``task/`` and
``learning/plan`` in the task frame of SPEC eq. 6, box at the origin, goal on +x):

- every tick, buffered and sent as columns: the odometry pose as the transform of
  ``world/odometry`` (a static marker and ``/heading``), whose frame ``world/sonar`` (the rays
  that saw something), ``world/camera/fov`` (a static wedge) and ``world/camera/blobs`` are in,
  so their own geometry is in the robot frame; ``world/cmd_vel`` (the command answered:
  linear m/s and angular rad/s);
- every ``estimate_period`` of simulated time and at every learning step:
  ``world/estimate/box`` and ``world/estimate/goal`` with ``.../ellipse`` (the ``n_sigma``
  uncertainty ellipses of the Kalman filters);
- every learning step: ``learning/transition`` (text and the numbers), ``task/robot`` (+
  ``/heading``), ``task/cell`` (the current cell highlighted), ``task/state``,
  ``world/estimate/task_frame``, ``learning/q`` and ``learning/vssp`` (one series per action),
  ``learning/plan`` (the stochastic shortest path through the cells) with
  ``learning/plan/value`` (its Vssp) and ``learning/plan/cost``, the same path on the learned
  graph (``learning/graph/plan``: its first node, the current state, in red),
  ``learning/episode_steps`` (approach and turn steps so far in this task episode);
- at episode ends: ``learning/steps/<subtask>``, ``learning/episodes`` (text),
  ``learning/graph/<subtask>`` (the learned transition graph) and
  ``learning/q_table/<subtask>``; at the end of a whole-task episode ``task/episodes`` (text);
- static: ``task/frame``, ``task/box``, ``task/cells`` (all 36), ``task/region_a``, the
  learned graph's grid and the series styles; ``task/subtask`` whenever the sub-task changes.

The learned graph is drawn in a 2D view on :func:`graph_positions`' grid (a column per
bearing sector, a row per ring, each state at its heading on a clock face in its cell), with
the cells as boxes and their headings as labels: in the task frame's metres the states of a
cell lie centimetres apart and pile up into one spot, and a graph view draws every label
(and a box per entity) over the nodes. Entities: ``learning/graph/<subtask>`` (the states)
and ``.../edges`` (arrows), ``learning/graph/plan`` and ``.../path``, static
``learning/graph/cells``, ``learning/graph/region_a`` and ``learning/graph/axes``.

A plan is a fresh path of bounded length each step (never a growing one), and the graph and Q
tables, which grow with what was learned, are logged only at episode ends.

:class:`Recorder` is what :class:`TaskRecording` feeds; :class:`Recorders` feeds several
(this Rerun recorder and the run log's ``controller.runlog.RunRecorder``) from one hook.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any, Protocol

import msgspec
import numpy as np
import numpy.typing as npt

from controller.answer_first import unwrap
from controller.durable import DurableLearner
from controller.results import EpisodeRecord
from controller.runlog import Moments, RunLogWriter, RunRecorder, moments
from controller.task.agents import LEARNED_SUBTASKS
from controller.task.behaviour import BoxPushTask, EpisodeEnd, Subtask, Transition
from controller.task.discretiser import (
    N_HEADINGS,
    N_SECTORS,
    REGION_A_SECTORS,
    Discretiser,
    DiscretiserConfig,
)
from controller.task.primitives import Primitive
from interfaces.messages import (
    N_SONARS,
    Blob,
    BlobList,
    CmdVel,
    Odometry,
    SonarGeometry,
    SonarScan,
)
from runtime.recording.draw import planar, yaw_quaternions
from runtime.recording.process import RecorderProcess, RemoteRecording
from runtime.recording.stream import Recording, Stamp

ACTION_NAMES = [primitive.name.lower() for primitive in Primitive]
"""Series names of the per-action plots, in action-id order."""


ODOMETRY_COLOUR = (40, 110, 230)
OBJECT_COLOURS = {"box": (230, 120, 20), "goal": (40, 180, 60)}
"""Colours of the box and the goal: their estimates and the camera blobs of each."""
ELLIPSE_ALPHA = 70
SONAR_COLOUR = (200, 60, 200)
CAMERA_COLOUR = (230, 200, 40)
CELL_COLOUR = (170, 170, 170)
REGION_A_COLOUR = (40, 180, 60)
HIGHLIGHT_COLOUR = (230, 40, 40)
PLAN_COLOUR = (40, 110, 230)
LINE = 0.01
"""Line radius (m) of thin outlines."""

TIME_TOLERANCE = 1e-6
"""Seconds of float error tolerated when comparing simulated times (stamps are tick * dt)."""

ROBOT_FRAME = "tf#/world/odometry"
"""The frame rerun derives from the ``world/odometry`` entity (its transform is the odometry
pose); the sonar and camera entities are placed in it with ``CoordinateFrame``."""

UP = np.array([0.0, 0.0, 1.0], dtype=np.float32)
"""+z: highlights are lifted a little above the outlines they cover."""

ARC_POINTS = 7
"""Points per arc of a cell outline (every 5 degrees of a 30-degree sector)."""

OPEN_RING_DEPTH = 0.6
"""How far (m) beyond its inner bound the open outer ring is drawn."""

DEFAULT_SONAR_ANGLES = tuple(2.0 * math.pi * i / N_SONARS for i in range(N_SONARS))
"""The paper's ring: 16 sonars evenly spaced from straight ahead, counter-clockwise (rad)."""

CAMERA_DRAW_RANGE = 4.0
"""How far (m) the camera's view wedge is drawn when the caller does not say."""

GRAPH_CELL = (100.0, 150.0)
"""Width and height (units of the graph's 2D view, +y down) of a position cell in its grid."""

GRAPH_CLOCK = 42.0
"""Radius of the clock face on which a cell's states sit by heading (same units)."""

GRAPH_NODE_RADIUS = 4.0
"""Radius of a learned state (same units); the plan's are larger."""

GRAPH_COLOURS = {"approach": (90, 90, 90), "turn": (230, 140, 30)}
"""Colours of the learned states and transitions of each sub-task."""

GRAPH_EDGE_ALPHA = 150
"""Opacity of the learned transitions' arrows, so crossing ones stay legible."""

STEPS_COLOURS = {"approach": (40, 110, 230), "turn": (230, 140, 30)}
"""Colours of each sub-task's learning curve (``learning/steps/<subtask>``)."""

HEADING_OFFSET = 0.06
"""A state is drawn this far (m) from its cell centre, towards its heading, so the states of
one cell (and the path through them) stay apart."""


class PointEstimate(Protocol):
    """An estimated position (m) with its 2x2 covariance (m^2), e.g. ``perception.box``."""

    @property
    def x(self) -> float: ...

    @property
    def y(self) -> float: ...

    @property
    def covariance(self) -> np.ndarray: ...


class Recorder(Protocol):
    """What :class:`TaskRecording` records into: one method per kind of row, each stamped.
    Units as in :class:`ControllerRecorder`, whose methods say what each is."""

    @property
    def enabled(self) -> bool: ...

    def tick(self, at: Stamp, odom: Odometry, scan: SonarScan | None, blobs: BlobList | None,
             command: CmdVel | None = None) -> None: ...

    def estimates(self, at: Stamp, box: Any, goal: Any) -> None: ...

    def subtask(self, at: Stamp, subtask: str) -> None: ...

    def transition(self, at: Stamp, subtask: str, s: int, a: int, r: float, s_next: int,
                   terminated: bool) -> None: ...

    def episode_steps(self, at: Stamp, approach: int, turn: int) -> None: ...

    def task_state(self, at: Stamp, state: int, pose: tuple[float, float, float]) -> None: ...

    def task_frame(self, at: Stamp, box: tuple[float, float], goal: tuple[float, float]
                   ) -> None: ...

    def values(self, at: Stamp, q: Sequence[float], vssp: Sequence[float]) -> None: ...

    def plan(self, at: Stamp, path: Sequence[int], value: float, cost: float) -> None: ...

    def episode_end(self, at: Stamp, subtask: str, steps: int, ticks: int, outcome: str, *,
                    learned: bool) -> None: ...

    def model(self, at: Stamp, subtask: str, state: npt.ArrayLike, next_state: npt.ArrayLike,
              q_table: npt.ArrayLike) -> None: ...

    def geometry(self, at: Stamp, geometry: SonarGeometry) -> None: ...

    def result(self, at: Stamp, record: EpisodeRecord) -> None: ...


class ControllerRecorder:
    """Logs the controller's view of one run; every method is a no-op when recording is off.

    ``sonar_angles`` (rad, robot frame) and ``sonar_mount_radius`` (m) place the sonar rays;
    ``camera_fov`` (rad) and ``camera_range`` (m) draw the camera's view.
    """

    def __init__(
        self,
        recording: Recording,
        discretiser: Discretiser | None = None,
        *,
        sonar_angles: Sequence[float] = DEFAULT_SONAR_ANGLES,
        camera_fov: float = math.radians(60.0),
        camera_range: float = CAMERA_DRAW_RANGE,
        robot_radius: float = 0.18,
        sonar_mount_radius: float | None = None,
        box_side: float = 0.3,
        n_sigma: float = 2.0,
    ) -> None:
        for name, value in (("camera_fov", camera_fov), ("camera_range", camera_range),
                            ("robot_radius", robot_radius), ("n_sigma", n_sigma)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        self._rec = recording
        self.discretiser = discretiser or Discretiser()
        self._sonar_angles = np.asarray(sonar_angles, dtype=np.float64)
        self._camera_fov = camera_fov
        self._camera_range = camera_range
        self._robot_radius = robot_radius
        self._mount = robot_radius if sonar_mount_radius is None else sonar_mount_radius
        self._n_sigma = n_sigma
        self._box_side = box_side
        self._subtask = ""
        self._outlines = cell_outlines(self.discretiser)
        self._positions = state_positions(self.discretiser)
        self._graph_positions = graph_positions(self.discretiser)
        channel = recording.channel
        self._ticks = channel(self._render_ticks)
        self._estimates = channel(self._render_estimates)
        self._transitions = channel(self._render_transitions)
        self._task = channel(self._render_task)
        self._frame = channel(self._render_frame)
        self._values = channel(self._render_values)
        self._progress = channel(self._render_progress)
        self._plans = channel(self._render_plans)
        if recording.enabled:
            self._log_static(recording.sdk)

    @property
    def enabled(self) -> bool:
        """Whether anything is recorded (callers may skip gathering data when not)."""
        return self._rec.enabled

    # -- every tick ------------------------------------------------------------------------------

    def tick(self, at: Stamp, odom: Odometry, scan: SonarScan | None, blobs: BlobList | None,
             command: CmdVel | None = None) -> None:
        """One control tick: the odometry pose, the sonar rays that saw something, the
        camera's blobs and the command answered (a missing scan, frame or command draws
        none). The messages themselves are buffered (they are immutable): all the geometry
        is computed, vectorised, at flush."""
        self._ticks.append(at, (odom, scan, blobs, command))

    def tick_values(self, at: Stamp, odom: tuple[Any, ...], scan: tuple[Any, ...] | None,
                    blobs: tuple[float, int, list[tuple[Any, ...]]] | None,
                    command: tuple[Any, ...] | None) -> None:
        """:meth:`tick` with its messages as the field values a
        :class:`ControllerRecorderClient` sends (:func:`msgspec.structs.astuple`; the blob
        list as its stamp, tick and blobs)."""
        self.tick(at, Odometry(*odom), None if scan is None else SonarScan(*scan),
                  None if blobs is None else BlobList([Blob(*b) for b in blobs[2]], *blobs[:2]),
                  None if command is None else CmdVel(*command))

    def geometry(self, at: Stamp, geometry: SonarGeometry) -> None:
        """The sonar ring as its driver describes it: rays are drawn at its angles from now
        on (and for the ticks still buffered)."""
        self._sonar_angles = np.asarray(geometry.angles, dtype=np.float64)

    def result(self, at: Stamp, record: EpisodeRecord) -> None:
        """A whole-task episode ended: one line of ``task/episodes``."""
        if not self._rec.enabled:
            return
        text = (f"episode {record.episode} ({record.scenario or 'no scenario'}): "
                f"{record.outcome}{', box in goal' if record.success else ''}; learning steps "
                f"{record.steps}, ticks {sum(record.ticks.values())}")
        self._rec.log("task/episodes", at, lambda: [self._rec.sdk.TextLog(text)])

    def estimates(self, at: Stamp, box: PointEstimate | None, goal: PointEstimate | None) -> None:
        """The filtered box and goal positions with their covariances (None: not seen yet,
        nothing drawn). Shown until the next call: callers may sample it less than every tick."""
        if self._rec.enabled:
            self.estimate_moments(at, moments(box), moments(goal))

    def estimate_moments(self, at: Stamp, box: Moments | None, goal: Moments | None) -> None:
        """:meth:`estimates` as :func:`controller.runlog.moments` gives them (what a
        :class:`ControllerRecorderClient` sends, read when the call was made)."""
        self._estimates.append(at, (box, goal))

    # -- every learning step -----------------------------------------------------------------

    def subtask(self, at: Stamp, subtask: str) -> None:
        """The current sub-task; logged when it changes."""
        if subtask != self._subtask and self._rec.enabled:
            self._subtask = subtask
            text = f"sub-task: {subtask}"
            self._rec.log("task/subtask", at, lambda: [self._rec.sdk.TextLog(text)])

    def transition(
        self, at: Stamp, subtask: str, s: int, a: int, r: float, s_next: int, terminated: bool
    ) -> None:
        """One learning step as the learner saw it (states in the sub-task's own numbering)."""
        self._transitions.append(at, (subtask, s, a, r, s_next, terminated))

    def episode_steps(self, at: Stamp, approach: int, turn: int) -> None:
        """Learning steps of approach and turn so far in the current task episode: on the
        ``episode`` timeline the last value of each episode is its total."""
        self._progress.append(at, (approach, turn))

    def task_state(self, at: Stamp, state: int, pose: tuple[float, float, float]) -> None:
        """The full discrete state (0..431) and the robot's task-frame pose (m, m, rad)."""
        self._task.append(at, (state, *pose))

    def task_frame(self, at: Stamp, box: tuple[float, float], goal: tuple[float, float]) -> None:
        """The task frame (eq. 6) in the map: axes at the estimated box, x towards the goal."""
        self._frame.append(at, (*box, *goal))

    def values(self, at: Stamp, q: Sequence[float], vssp: Sequence[float]) -> None:
        """Q(s, .) and Vssp(s, .) of the current state, one value per action."""
        if len(q) != len(ACTION_NAMES) or len(vssp) != len(ACTION_NAMES):
            raise ValueError(f"q and vssp need {len(ACTION_NAMES)} values, got {len(q)}, "
                             f"{len(vssp)}")
        self._values.append(at, (*q, *vssp))

    def plan(self, at: Stamp, path: Sequence[int], value: float, cost: float) -> None:
        """The stochastic shortest path from the current state (full state ids, possibly
        empty), its Vssp and its eq. 1 cost."""
        self._plans.append(at, (tuple(path), value, cost))

    # -- at episode ends ---------------------------------------------------------------------

    def episode_end(
        self, at: Stamp, subtask: str, steps: int, ticks: int, outcome: str, *, learned: bool
    ) -> None:
        """A sub-task episode ended after ``steps`` learning steps (``ticks`` control
        periods); ``learned`` sub-tasks get a point on ``learning/steps/<subtask>``. Has
        everything buffered sent, so a viewer is up to date at every episode end."""
        if not self._rec.enabled:
            return
        rr = self._rec.sdk
        if learned:
            self._rec.log(f"learning/steps/{subtask}", at, lambda: [rr.Scalars(float(steps))])
        text = f"episode {at.episode}: {subtask} {outcome} after {steps} steps, {ticks} ticks"
        self._rec.log("learning/episodes", at, lambda: [rr.TextLog(text)])
        self._rec.flush()

    def model(
        self,
        at: Stamp,
        subtask: str,
        state: npt.ArrayLike,
        next_state: npt.ArrayLike,
        q_table: npt.ArrayLike,
    ) -> None:
        """The learned transition graph (edges ``state -> next_state``, full state ids, any
        action) and the sub-task's Q table (states x actions). Bulk data: episode ends only;
        copied here, drawn on the sender thread."""
        if not self._rec.enabled:
            return
        edges = np.stack([np.asarray(state), np.asarray(next_state)], axis=1)
        table = np.array(q_table, dtype=np.float32)
        path = f"learning/graph/{subtask}"
        self._rec.log(path, at, lambda: self._graph_nodes(subtask, edges))
        self._rec.log(f"{path}/edges", at, lambda: self._graph_arrows(subtask, edges))
        self._rec.log(f"learning/q_table/{subtask}", at, lambda: [
            self._rec.sdk.Tensor(table, dim_names=("state", "action"))])

    def _graph_nodes(self, subtask: str, edges: np.ndarray) -> list[Any]:
        """The states of the learned transitions, on the layout grid."""
        nodes = np.unique(distinct_moves(edges))
        return [self._rec.sdk.Points2D(
            self._graph_positions[nodes], radii=GRAPH_NODE_RADIUS,
            colors=GRAPH_COLOURS.get(subtask, CELL_COLOUR), labels=[f"s={n}" for n in nodes],
            show_labels=False, draw_order=3.0)]

    def _graph_arrows(self, subtask: str, edges: np.ndarray) -> list[Any]:
        """The distinct learned transitions as arrows from state to state, shortened at both
        ends so the heads are not hidden under the nodes."""
        pairs = distinct_moves(edges)
        start, end = self._graph_positions[pairs[:, 0]], self._graph_positions[pairs[:, 1]]
        along = end - start
        gap = along / np.linalg.norm(along, axis=1, keepdims=True) * 1.5 * GRAPH_NODE_RADIUS
        colour = (*GRAPH_COLOURS.get(subtask, CELL_COLOUR), GRAPH_EDGE_ALPHA)
        return [self._rec.sdk.Arrows2D(origins=start + gap, vectors=along - 2 * gap, radii=0.8,
                                       colors=colour, draw_order=2.0)]

    # -- rendering -----------------------------------------------------------------------------

    def _log_static(self, rr: Any) -> None:
        static = self._rec.static
        r = self._robot_radius
        static("world/odometry", rr.Points3D([(0, 0, 0.01)], radii=0.04, colors=ODOMETRY_COLOUR))
        static("world/odometry/heading", rr.Arrows3D(
            vectors=[(r, 0, 0)], origins=[(0, 0, 0.01)], radii=LINE, colors=ODOMETRY_COLOUR))
        static("world/sonar", rr.Arrows3D.from_fields(
            origins=[(0, 0, 0.02)], radii=0.005, colors=SONAR_COLOUR))
        half, reach = self._camera_fov / 2, self._camera_range
        wedge = planar([0, reach * math.cos(half), reach * math.cos(half), 0],
                       [0, reach * math.sin(half), -reach * math.sin(half), 0], 0.01)
        static("world/camera/fov", rr.LineStrips3D([wedge], radii=LINE, colors=CAMERA_COLOUR))
        static("world/camera/blobs", rr.Points3D.from_fields(radii=0.05))
        for path in ("world/sonar", "world/camera/fov", "world/camera/blobs"):
            static(path, rr.CoordinateFrame(ROBOT_FRAME))
        static("world/estimate/task_frame", rr.Arrows3D.from_fields(
            radii=LINE, colors=[(230, 40, 40), (40, 180, 60)], labels=["task x (to goal)", "y"]))
        for name, colour in OBJECT_COLOURS.items():
            static(f"world/estimate/{name}",
                   rr.Points3D.from_fields(radii=0.03, colors=colour, labels=f"{name} estimate"))
            static(f"world/estimate/{name}/ellipse", rr.Ellipsoids3D.from_fields(
                colors=(*colour, ELLIPSE_ALPHA), fill_mode="solid"))
        axes = planar([0.5, 0.0], [0.0, 0.5])
        static("task/frame", rr.Arrows3D(
            vectors=axes, colors=[(230, 40, 40), (40, 180, 60)], labels=["x: to goal", "y"]))
        half = self._box_side / 2
        static("task/box", rr.Boxes3D(half_sizes=[(half, half, half)], centers=[(0, 0, half)],
                                      colors=OBJECT_COLOURS["box"]))
        static("task/cells", rr.LineStrips3D(
            list(self._outlines), radii=0.004, colors=CELL_COLOUR,
            labels=[f"cell {c}" for c in range(len(self._outlines))], show_labels=False))
        region_a = [self._outlines[sector] for sector in REGION_A_SECTORS]
        static("task/region_a", rr.LineStrips3D(
            region_a, radii=0.012, colors=REGION_A_COLOUR, labels=["A", "A"]))
        static("task/cell", rr.LineStrips3D.from_fields(radii=0.015, colors=HIGHLIGHT_COLOUR))
        static("task/robot", rr.Points3D.from_fields(radii=0.05, colors=ODOMETRY_COLOUR))
        static("task/robot/heading", rr.Arrows3D.from_fields(radii=LINE, colors=ODOMETRY_COLOUR))
        static("learning/plan", rr.LineStrips3D.from_fields(radii=0.01, colors=PLAN_COLOUR))
        for path in ("learning/q", "learning/vssp"):
            static(path, rr.SeriesLines(names=ACTION_NAMES))
        static("learning/episode_steps", rr.SeriesLines(names=list(LEARNED_SUBTASKS)))
        for name in LEARNED_SUBTASKS:
            colour = STEPS_COLOURS[name]
            static(f"learning/steps/{name}", rr.SeriesLines(names=name, colors=colour),
                   rr.SeriesPoints(names=name, colors=colour, marker_sizes=3.0))
        static("world/cmd_vel", rr.SeriesLines(names=["linear (m/s)", "angular (rad/s)"]))
        self._log_graph_grid(rr)

    def _log_graph_grid(self, rr: Any) -> None:
        """The learned graph's grid: a box per position cell (region A's in green) and the
        headings of its columns (bearing from the box) and rows (distance rings), short
        enough to stay apart over cells some 60 pixels wide."""
        static = self._rec.static
        width, height = GRAPH_CELL
        rings = self.discretiser.n_rings
        corners = [(sector * width, ring * height) for ring in range(rings)
                   for sector in range(N_SECTORS)]
        static("learning/graph/cells", rr.Boxes2D(
            mins=corners, sizes=[GRAPH_CELL] * len(corners), colors=CELL_COLOUR, radii=0.6,
            draw_order=1.0))
        static("learning/graph/region_a", rr.Boxes2D(
            mins=[(sector * width, 0.0) for sector in REGION_A_SECTORS],
            sizes=[GRAPH_CELL] * len(REGION_A_SECTORS), colors=REGION_A_COLOUR, radii=1.2,
            draw_order=1.5))
        bounds = [0.0, *self.discretiser.config.ring_bounds]
        distances = [f"< {bounds[1]:g} m", *(f"{a:g}-{b:g} m" for a, b in zip(
            bounds[1:], bounds[2:], strict=False)), f"> {bounds[-1]:g} m"]
        step = 360 // N_SECTORS
        bearings = [f"{k * step}-{(k + 1) * step}°" for k in range(N_SECTORS)]
        positions = [*(((k + 0.5) * width, -0.15 * height) for k in range(N_SECTORS)),
                     *((-0.5 * width, (r + 0.5) * height) for r in range(rings))]
        static("learning/graph/axes", rr.Points2D(
            positions, radii=0.5, colors=CELL_COLOUR, labels=[*bearings, *distances],
            show_labels=True))
        static("learning/graph/plan/path", rr.LineStrips2D.from_fields(
            radii=2.0, colors=PLAN_COLOUR, draw_order=4.0))
        static("learning/graph/plan", rr.Points2D.from_fields(draw_order=5.0, show_labels=False))

    def _render_ticks(
        self, rows: list[tuple[Odometry, SonarScan | None, BlobList | None, CmdVel | None]]
    ) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        x, y, theta = np.asarray([(r[0].x, r[0].y, r[0].theta) for r in rows],
                                 dtype=np.float64).T
        # The odometry pose is the transform of world/odometry, whose frame the robot-mounted
        # entities are in: their own geometry (rays, view wedge, blobs) is static or small.
        pose = rr.Transform3D.columns(translation=planar(x, y), quaternion=yaw_quaternions(theta))
        commands = [r[3] for r in rows]
        velocities = np.asarray([(c.linear, c.angular) for c in commands if c is not None],
                                dtype=np.float64).reshape(-1, 2)
        answered = [0 if c is None else 2 for c in commands]
        return [
            ("world/odometry", pose),
            ("world/sonar", self._sonar_columns(rr, [r[1] for r in rows])),
            ("world/camera/blobs", self._blob_columns(rr, [r[2] for r in rows])),
            ("world/cmd_vel", rr.Scalars.columns(scalars=velocities.ravel()).partition(answered)),
        ]

    def _sonar_columns(self, rr: Any, scans: list[SonarScan | None]) -> Any:
        """Rays (robot frame) from the centre through each transducer to its echo; invalid
        readings and those that saw nothing (``max_range``) are left out."""
        n = self._sonar_angles.size
        scanned = [scan for scan in scans if scan is not None]
        seen = np.zeros((len(scans), n), dtype=bool)
        reach = np.zeros((len(scans), n))
        if scanned:
            rows = np.asarray([scan is not None for scan in scans])
            ranges = np.asarray([scan.ranges for scan in scanned], dtype=np.float64)
            limits = np.asarray([scan.max_range for scan in scanned])[:, None]
            valid = np.asarray([scan.valid for scan in scanned], dtype=bool)
            seen[rows] = valid & (ranges < limits)
            reach[rows] = self._mount + ranges
        angles = np.broadcast_to(self._sonar_angles, seen.shape)[seen]
        vectors = planar(reach[seen] * np.cos(angles), reach[seen] * np.sin(angles))
        return rr.Arrows3D.columns(vectors=vectors).partition(seen.sum(axis=1))

    def _blob_columns(self, rr: Any, frames: list[BlobList | None]) -> Any:
        """Each blob (robot frame) at its bearing and range, in its object's colour."""
        blobs = [blob for frame in frames if frame is not None for blob in frame.blobs]
        bearing = np.asarray([b.bearing for b in blobs], dtype=np.float64)
        rng = np.asarray([b.range for b in blobs], dtype=np.float64)
        points = planar(rng * np.cos(bearing), rng * np.sin(bearing), 0.05)
        colours = np.asarray([OBJECT_COLOURS.get(b.colour, CAMERA_COLOUR) for b in blobs],
                             dtype=np.uint8).reshape(-1, 3)
        counts = [0 if frame is None else len(frame.blobs) for frame in frames]
        return rr.Points3D.columns(positions=points, colors=colours).partition(counts)

    def _render_estimates(self, rows: list[tuple[Any, ...]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        return [
            *self._estimate_columns(rr, "box", [row[0] for row in rows]),
            *self._estimate_columns(rr, "goal", [row[1] for row in rows]),
        ]

    def _estimate_columns(
        self, rr: Any, name: str, moments: list[tuple[float, ...] | None]
    ) -> list[tuple[str, Any]]:
        """The estimate's point and its ``n_sigma`` ellipse (a flat ellipsoid: 2D views draw
        +y down, and Ellipses2D cannot rotate)."""
        known = np.asarray([m is not None for m in moments])
        values = np.asarray([m for m in moments if m is not None], dtype=np.float64)
        x, y, a, b, d = values.reshape(-1, 5).T
        covariance = np.stack([np.stack([a, b], -1), np.stack([b, d], -1)], -2)
        eigenvalues, eigenvectors = np.linalg.eigh(covariance)
        major = eigenvectors[:, :, 1]
        semi = self._n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
        half_sizes = np.stack([semi[:, 1], semi[:, 0], np.full_like(x, 0.002)], axis=-1)
        centres = planar(x, y, 0.02)
        angle = np.arctan2(major[:, 1], major[:, 0])
        lengths = known.astype(np.int64)
        return [
            (f"world/estimate/{name}", rr.Points3D.columns(positions=centres).partition(lengths)),
            (f"world/estimate/{name}/ellipse", rr.Ellipsoids3D.columns(
                centers=centres, half_sizes=half_sizes, quaternions=yaw_quaternions(angle)
            ).partition(lengths)),
        ]

    def _render_transitions(self, rows: list[tuple[Any, ...]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        text = [
            f"{sub} s={s} a={ACTION_NAMES[a]} r={r:g} s'={s2}" + (" (end)" if done else "")
            for sub, s, a, r, s2, done in rows
        ]
        subtask, s, a, r, s2, done = zip(*rows, strict=True)
        numbers = rr.AnyValues.columns(
            subtask=list(subtask), state=np.asarray(s), action=np.asarray(a),
            reward=np.asarray(r, dtype=np.float64), next_state=np.asarray(s2),
            terminated=np.asarray(done, dtype=bool),
        )
        return [("learning/transition", [*rr.TextLog.columns(text=text), *numbers])]

    def _render_task(self, rows: list[tuple[float, ...]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        state = np.asarray([row[0] for row in rows], dtype=np.int64)
        x, y, heading = np.asarray([row[1:] for row in rows]).T
        cells = state // N_HEADINGS
        at = planar(x, y, 0.05)
        arrow = planar(0.15 * np.cos(heading), 0.15 * np.sin(heading))
        outlines = self._outlines[cells]
        return [
            ("task/robot", rr.Points3D.columns(positions=at, labels=[f"s={s}" for s in state])),
            ("task/robot/heading", rr.Arrows3D.columns(origins=at, vectors=arrow)),
            ("task/cell", rr.LineStrips3D.columns(strips=outlines + np.float32(0.003) * UP)),
            ("task/state", rr.Scalars.columns(scalars=state.astype(np.float64))),
        ]

    def _render_frame(self, rows: list[tuple[float, ...]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        bx, by, gx, gy = np.asarray(rows).T
        direction = np.arctan2(gy - by, gx - bx)
        x_axis = planar(0.5 * np.cos(direction), 0.5 * np.sin(direction))
        y_axis = planar(-0.5 * np.sin(direction), 0.5 * np.cos(direction))
        origins = np.repeat(planar(bx, by, 0.03), 2, axis=0)
        vectors = np.stack([x_axis, y_axis], axis=1).reshape(-1, 3)
        columns = rr.Arrows3D.columns(origins=origins, vectors=vectors)
        return [("world/estimate/task_frame", columns.partition([2] * len(rows)))]

    def _render_progress(self, rows: list[tuple[int, int]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        counts = np.asarray(rows, dtype=np.float64)
        columns = rr.Scalars.columns(scalars=counts.ravel()).partition([2] * len(rows))
        return [("learning/episode_steps", columns)]

    def _render_values(self, rows: list[tuple[float, ...]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        values = np.asarray(rows, dtype=np.float64)
        n = len(ACTION_NAMES)
        lengths = [n] * len(rows)
        return [
            ("learning/q",
             rr.Scalars.columns(scalars=values[:, :n].ravel()).partition(lengths)),
            ("learning/vssp",
             rr.Scalars.columns(scalars=values[:, n:].ravel()).partition(lengths)),
        ]

    def _render_plans(self, rows: list[tuple[Any, ...]]) -> list[tuple[str, Any]]:
        rr = self._rec.sdk
        points = [self._positions[list(path)] for path, _, _ in rows if path]
        strips = [planar(p[:, 0], p[:, 1], 0.04) for p in points]
        labels = [f"Vssp {value:.3g}, cost {cost:.3g}" for path, value, cost in rows if path]
        lengths = [1 if path else 0 for path, _, _ in rows]
        value = np.asarray([row[1] for row in rows], dtype=np.float64)
        cost = np.asarray([row[2] for row in rows], dtype=np.float64)
        cost[~np.isfinite(cost)] = np.nan  # no path: a gap in the plot
        return [
            ("learning/plan",
             rr.LineStrips3D.columns(strips=strips, labels=labels).partition(lengths)),
            ("learning/plan/value", rr.Scalars.columns(scalars=value)),
            ("learning/plan/cost", rr.Scalars.columns(scalars=cost)),
            *self._plan_graph_columns(rr, [row[0] for row in rows]),
        ]

    def _plan_graph_columns(
        self, rr: Any, paths: list[tuple[int, ...]]
    ) -> list[tuple[str, Any]]:
        """Each plan on the learned graph's grid: its states (the first, the current state,
        larger and red) and the path through them."""
        states = np.asarray([s for path in paths for s in path], dtype=np.int64)
        offsets = np.cumsum([0, *map(len, paths)])[:-1]
        first = np.zeros(len(states), dtype=bool)
        first[[offset for offset, path in zip(offsets, paths, strict=True) if path]] = True
        colours = np.where(first[:, None], HIGHLIGHT_COLOUR, PLAN_COLOUR).astype(np.uint8)
        radii = np.where(first, 2.5 * GRAPH_NODE_RADIUS, 1.5 * GRAPH_NODE_RADIUS)
        lengths = [len(path) for path in paths]
        strips = [self._graph_positions[list(path)] for path in paths if path]
        return [
            ("learning/graph/plan", rr.Points2D.columns(
                positions=self._graph_positions[states], colors=colours, radii=radii,
                labels=[f"s={s}" for s in states]).partition(lengths)),
            ("learning/graph/plan/path", rr.LineStrips2D.columns(strips=strips).partition(
                [1 if path else 0 for path in paths])),
        ]


# -- geometry of the task view ---------------------------------------------------------------


def ring_radii(discretiser: Discretiser) -> list[tuple[float, float]]:
    """Inner and outer drawing radius (m) of each ring; the open outer ring gets a depth."""
    bounds = [0.0, *discretiser.config.ring_bounds]
    return [
        (bounds[i], bounds[i + 1] if i + 1 < len(bounds) else bounds[i] + OPEN_RING_DEPTH)
        for i in range(discretiser.n_rings)
    ]


def cell_outlines(discretiser: Discretiser) -> np.ndarray:
    """(cells, points, 3) closed outlines of the position cells in the task frame, indexed by
    cell id = ring * 12 + sector (sector k spans bearings [30k, 30k + 30) degrees)."""
    outlines = []
    for inner, outer in ring_radii(discretiser):
        for sector in range(N_SECTORS):
            arc = np.linspace(sector, sector + 1, ARC_POINTS) * (2.0 * np.pi / N_SECTORS)
            radius = np.concatenate([np.full(ARC_POINTS, inner), np.full(ARC_POINTS, outer),
                                     [inner]])
            angle = np.concatenate([arc, arc[::-1], arc[:1]])
            outlines.append(planar(radius * np.cos(angle), radius * np.sin(angle)))
    return np.stack(outlines)


def state_positions(discretiser: Discretiser) -> np.ndarray:
    """(states, 2) task-frame points (m) standing for each full state id: its cell's centre,
    moved ``HEADING_OFFSET`` towards its heading sector."""
    radii = ring_radii(discretiser)
    positions = np.empty((discretiser.n_states, 2))
    for state in range(discretiser.n_states):
        ring, sector, heading = discretiser.parts(state)
        radius = sum(radii[ring]) / 2.0
        bearing = (sector + 0.5) * 2.0 * np.pi / N_SECTORS
        facing = heading * 2.0 * np.pi / N_HEADINGS
        positions[state] = (
            radius * np.cos(bearing) + HEADING_OFFSET * np.cos(facing),
            radius * np.sin(bearing) + HEADING_OFFSET * np.sin(facing),
        )
    return positions


def distinct_moves(edges: np.ndarray) -> np.ndarray:
    """The distinct ``(state, next_state)`` rows of ``edges`` that change the state."""
    pairs = np.unique(edges, axis=0)
    return pairs[pairs[:, 0] != pairs[:, 1]]


def graph_positions(discretiser: Discretiser) -> np.ndarray:
    """(states, 2) places (2D view units, +y down) of each full state id in the learned
    graph's grid: column = bearing sector, row = ring (nearest the box on top), and within
    the cell a point on a clock face at the state's heading (counter-clockwise from +x, which
    points to the right)."""
    width, height = GRAPH_CELL
    positions = np.empty((discretiser.n_states, 2))
    for state in range(discretiser.n_states):
        ring, sector, heading = discretiser.parts(state)
        facing = heading * 2.0 * np.pi / N_HEADINGS
        positions[state] = (
            (sector + 0.5) * width + GRAPH_CLOCK * np.cos(facing),
            (ring + 0.5) * height - GRAPH_CLOCK * np.sin(facing),
        )
    return positions


# -- feeding the recorder from a running task -------------------------------------------------


class TaskRecording:
    """Hooks a :class:`ControllerRecorder` to a :class:`BoxPushTask` and its agents.

    Pass :meth:`on_step` and :meth:`on_episode` as the task's callbacks (or call them from
    yours) and call :meth:`tick` right after every ``task.tick``: the callbacks fire inside
    ``task.tick``, before this tick's odometry is known here, so they only queue their event
    and :meth:`tick` records it with the odometry and estimates the task just used. Learning
    steps are counted over the whole run (the ``step`` timeline); the ``episode`` timeline is
    the task's episode.
    """

    def __init__(
        self, recorder: Recorder, task: BoxPushTask, *, estimate_period: float = 0.5
    ) -> None:
        if not estimate_period >= 0.0:
            raise ValueError(f"estimate_period must be >= 0 s, got {estimate_period}")
        self.recorder = recorder
        self.task = task
        self.estimate_period = estimate_period
        """Simulated seconds between two recorded estimates (reading them costs the filter a
        predict step each time: every tick would be ~15 us of the loop)."""
        self.step = 0
        self._events: list[tuple[int, Transition | EpisodeEnd]] = []
        self._estimated_at = -math.inf
        self._at = Stamp(0.0, 0, task.episode)
        """The latest tick's stamp: what node-level events (geometry, results) are stamped
        with."""
        self._episode = task.episode
        self._episode_steps: dict[str, int] = dict.fromkeys(LEARNED_SUBTASKS, 0)

    def on_step(self, transition: Transition) -> None:
        """Queue a finished learning step (recorded at the next :meth:`tick`)."""
        self.step += 1
        if self.recorder.enabled:
            self._events.append((self.step, transition))

    def on_episode(self, end: EpisodeEnd) -> None:
        """Queue a finished sub-task episode (recorded at the next :meth:`tick`)."""
        if self.recorder.enabled and end.outcome != "interrupted":
            self._events.append((self.step, end))

    def on_geometry(self, geometry: SonarGeometry) -> None:
        """The sonar ring's geometry, when the controller learns it (at start-up or later)."""
        if self.recorder.enabled:
            self.recorder.geometry(self._at, geometry)

    def on_result(self, record: EpisodeRecord) -> None:
        """A whole-task episode ended (the controller's record of it)."""
        if self.recorder.enabled:
            self.recorder.result(self._at, record)

    def tick(self, odom: Odometry, blobs: BlobList | None, sonar: SonarScan | None,
             command: CmdVel | None = None) -> None:
        """Record this tick's sensors, command and beliefs, then the steps and episodes it
        finished (``command`` None: the tick was not answered)."""
        recorder = self.recorder
        if not recorder.enabled:
            return
        task = self.task
        at = self._at = Stamp(odom.stamp, self.step, task.episode)
        recorder.subtask(at, task.subtask)  # a StrEnum: compared and shown as its name
        recorder.tick(at, odom, sonar, blobs, command)
        events, self._events = self._events, []
        if events or odom.stamp - self._estimated_at >= self.estimate_period - TIME_TOLERANCE:
            self._estimated_at = odom.stamp
            recorder.estimates(at, task.perception.box, task.perception.goal)
        for step, event in events:
            stamp = Stamp(odom.stamp, step, task.episode)
            if isinstance(event, Transition):
                self._record_step(stamp, odom, event)
            else:
                self._record_episode(stamp, event)

    def _record_step(self, at: Stamp, odom: Odometry, t: Transition) -> None:
        """The transition, the state it led to, Q and Vssp there and the plan from there."""
        recorder, task = self.recorder, self.task
        recorder.transition(at, str(t.subtask), t.s, t.a, t.r, t.s_next, t.terminated)
        if task.episode != self._episode:
            self._episode, self._episode_steps = task.episode, dict.fromkeys(LEARNED_SUBTASKS, 0)
        self._episode_steps[str(t.subtask)] += 1
        recorder.episode_steps(at, *self._episode_steps.values())
        perception = task.perception
        if task.state >= 0 and perception.box is not None and perception.goal is not None:
            recorder.task_state(at, task.state, perception.task_pose(odom))
            recorder.task_frame(at, perception.box.point, perception.goal.point)
        agent = self._learner(t.subtask)
        plan = getattr(agent, "plan", None)
        vssp = [0.0] * len(ACTION_NAMES)
        if plan is not None:
            vssp = [plan.value(t.s_next, a) for a in range(len(ACTION_NAMES))]
            path = [self._full(t.subtask, s) for s in plan.path(t.s_next)]
            recorder.plan(at, path, max(vssp), plan.cost(t.s_next))
        q = getattr(agent, "q", None)
        if q is not None:
            recorder.values(at, [float(v) for v in np.asarray(q)[t.s_next]], vssp)

    def _record_episode(self, at: Stamp, end: EpisodeEnd) -> None:
        """Steps of a sub-task episode; for a learned one also its model and Q table."""
        recorder = self.recorder
        agent = self._learner(end.subtask)
        recorder.episode_end(at, str(end.subtask), end.steps, end.ticks, end.outcome,
                             learned=agent is not None)
        model, q = getattr(agent, "model", None), getattr(agent, "q", None)
        if model is not None and q is not None:
            rows = model.rows()
            recorder.model(at, str(end.subtask), self._full(end.subtask, rows.state),
                           self._full(end.subtask, rows.next_state), q)

    def _learner(self, subtask: Subtask) -> object | None:
        """The learning agent of ``subtask`` (inside its durable journal when it has one),
        whose Q, plan and model are recorded; None for the rule sub-tasks."""
        agent = unwrap(self.task.agents.get(subtask))  # a real-time controller's wrapper
        return agent.agent if isinstance(agent, DurableLearner) else agent

    def _full(self, subtask: Subtask, local: Any) -> Any:
        """Full state ids (0..431) of the sub-task's own state ids (an int or an array)."""
        if subtask is not Subtask.TURN:
            return local
        turn_state = self.task.discretiser.turn_state
        if isinstance(local, np.ndarray):
            return np.asarray([turn_state(int(s)) for s in local], dtype=np.int64)
        return turn_state(int(local))


class Recorders:
    """Several recorders fed by one :class:`TaskRecording`, enabled when any is (each does
    nothing with what it gets while it is disabled itself)."""

    def __init__(self, *recorders: Recorder) -> None:
        self._all = recorders

    @property
    def enabled(self) -> bool:
        return any(r.enabled for r in self._all)

    def _each(self) -> tuple[Recorder, ...]:
        return self._all

    def tick(self, at: Stamp, odom: Odometry, scan: SonarScan | None, blobs: BlobList | None,
             command: CmdVel | None = None) -> None:
        for r in self._each():
            r.tick(at, odom, scan, blobs, command)

    def estimates(self, at: Stamp, box: Any, goal: Any) -> None:
        for r in self._each():
            r.estimates(at, box, goal)

    def subtask(self, at: Stamp, subtask: str) -> None:
        for r in self._each():
            r.subtask(at, subtask)

    def transition(self, at: Stamp, subtask: str, s: int, a: int, r: float, s_next: int,
                   terminated: bool) -> None:
        for rec in self._each():
            rec.transition(at, subtask, s, a, r, s_next, terminated)

    def episode_steps(self, at: Stamp, approach: int, turn: int) -> None:
        for r in self._each():
            r.episode_steps(at, approach, turn)

    def task_state(self, at: Stamp, state: int, pose: tuple[float, float, float]) -> None:
        for r in self._each():
            r.task_state(at, state, pose)

    def task_frame(self, at: Stamp, box: tuple[float, float], goal: tuple[float, float]
                   ) -> None:
        for r in self._each():
            r.task_frame(at, box, goal)

    def values(self, at: Stamp, q: Sequence[float], vssp: Sequence[float]) -> None:
        for r in self._each():
            r.values(at, q, vssp)

    def plan(self, at: Stamp, path: Sequence[int], value: float, cost: float) -> None:
        for r in self._each():
            r.plan(at, path, value, cost)

    def episode_end(self, at: Stamp, subtask: str, steps: int, ticks: int, outcome: str, *,
                    learned: bool) -> None:
        for r in self._each():
            r.episode_end(at, subtask, steps, ticks, outcome, learned=learned)

    def model(self, at: Stamp, subtask: str, state: npt.ArrayLike, next_state: npt.ArrayLike,
              q_table: npt.ArrayLike) -> None:
        for r in self._each():
            r.model(at, subtask, state, next_state, q_table)

    def geometry(self, at: Stamp, geometry: SonarGeometry) -> None:
        for r in self._each():
            r.geometry(at, geometry)

    def result(self, at: Stamp, record: EpisodeRecord) -> None:
        for r in self._each():
            r.result(at, record)


class ControllerRecorderClient:
    """A :class:`ControllerRecorder` in a recorder process (:mod:`runtime.recording.process`),
    as :class:`TaskRecording` calls it: each call is queued with arguments that no longer
    change (the estimates read into their moments, the model copied), and replayed there."""

    enabled = True

    def __init__(self, process: RecorderProcess) -> None:
        self._call = process.call
        self._subtask = ""

    def tick(self, at: Stamp, odom: Odometry, scan: SonarScan | None, blobs: BlobList | None,
             command: CmdVel | None = None) -> None:
        astuple = msgspec.structs.astuple  # plain tuples pickle ~3x faster than the messages
        self._call("tick_values", at, astuple(odom), None if scan is None else astuple(scan),
                   None if blobs is None else (blobs.stamp, blobs.tick,
                                               [astuple(b) for b in blobs.blobs]),
                   None if command is None else astuple(command))

    def estimates(self, at: Stamp, box: Any, goal: Any) -> None:
        self._call("estimate_moments", at, moments(box), moments(goal))

    def subtask(self, at: Stamp, subtask: str) -> None:
        if subtask != self._subtask:  # called every tick, drawn when it changes
            self._subtask = subtask
            self._call("subtask", at, str(subtask))

    def transition(self, at: Stamp, subtask: str, s: int, a: int, r: float, s_next: int,
                   terminated: bool) -> None:
        self._call("transition", at, subtask, s, a, r, s_next, terminated)

    def episode_steps(self, at: Stamp, approach: int, turn: int) -> None:
        self._call("episode_steps", at, approach, turn)

    def task_state(self, at: Stamp, state: int, pose: tuple[float, float, float]) -> None:
        self._call("task_state", at, state, tuple(pose))

    def task_frame(self, at: Stamp, box: tuple[float, float], goal: tuple[float, float]
                   ) -> None:
        self._call("task_frame", at, tuple(box), tuple(goal))

    def values(self, at: Stamp, q: Sequence[float], vssp: Sequence[float]) -> None:
        self._call("values", at, tuple(q), tuple(vssp))

    def plan(self, at: Stamp, path: Sequence[int], value: float, cost: float) -> None:
        self._call("plan", at, tuple(path), value, cost)

    def episode_end(self, at: Stamp, subtask: str, steps: int, ticks: int, outcome: str, *,
                    learned: bool) -> None:
        self._call("episode_end", at, subtask, steps, ticks, outcome, learned=learned)

    def model(self, at: Stamp, subtask: str, state: npt.ArrayLike, next_state: npt.ArrayLike,
              q_table: npt.ArrayLike) -> None:
        self._call("model", at, subtask, np.array(state), np.array(next_state),
                   np.array(q_table))

    def geometry(self, at: Stamp, geometry: SonarGeometry) -> None:
        self._call("geometry", at, geometry)

    def result(self, at: Stamp, record: EpisodeRecord) -> None:
        self._call("result", at, record)


def controller_recorder(recording: Recording, *, discretiser: DiscretiserConfig,
                        **drawing: Any) -> ControllerRecorder:
    """A :class:`ControllerRecorder` over ``recording`` with the cells of ``discretiser`` and
    the ``drawing`` options of its constructor (picklable: a recorder process's factory)."""
    return ControllerRecorder(recording, Discretiser(discretiser), **drawing)


def task_recording(
    recording: Recording | RemoteRecording,
    task: BoxPushTask,
    *,
    sonar_angles: Sequence[float] | None = None,
    runlog: RunLogWriter | None = None,
) -> TaskRecording:
    """The recorder of a controller running ``task``, into the Rerun ``recording`` (in this
    process, or a recorder process of a node's :class:`RemoteRecording`) and the ``runlog``
    (when given): camera view, robot and box sizes from the task's perception model, its
    discretiser's cells; the default sonar ring unless ``sonar_angles`` (rad, e.g. the base's
    ``SonarGeometry.angles``) says otherwise, until ``on_geometry`` tells."""
    model = task.perception.config
    recorders: list[Recorder] = []
    drawing: dict[str, Any] = {
        "sonar_angles": tuple(DEFAULT_SONAR_ANGLES if sonar_angles is None else sonar_angles),
        "camera_fov": model.fov,
        "robot_radius": model.robot_radius,
        "box_side": model.box_side,
    }
    if isinstance(recording, RemoteRecording):
        if recording.enabled:
            factory = functools.partial(controller_recorder,
                                        discretiser=task.discretiser.config, **drawing)
            recorders.append(ControllerRecorderClient(recording.start(factory)))
    elif recording.enabled or runlog is None:
        recorders.append(ControllerRecorder(recording, task.discretiser, **drawing))
    if not recorders and runlog is None:  # nothing records: a disabled in-process recorder
        recorders.append(ControllerRecorder(Recording(), task.discretiser, **drawing))
    if runlog is not None:
        recorders.append(RunRecorder(
            runlog, state_positions(task.discretiser), mount_radius=model.robot_radius,
            camera_fov=model.fov))
    return TaskRecording(recorders[0] if len(recorders) == 1 else Recorders(*recorders), task)
