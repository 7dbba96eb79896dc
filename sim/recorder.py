"""What the simulator records: the true world under ``world/truth`` (world frame, SI units).

Only the simulator knows the truth, so only it logs it; the controller draws what it believes
(``world/odometry``, ``world/estimate``) into the same map, and the two drift apart visibly.
The room's walls and uneven floor never change and are logged once as static data; the
true robot and box poses are buffered every tick and sent as columns; the goal is logged at
each reset. The simulator knows no learning steps, so its rows are on ``sim_time`` only.

The simulated base records through :class:`SimRecorderClient`: the recorder itself runs in a
recorder process (:mod:`runtime.recording.process`), off the base's critical path.
"""

from __future__ import annotations

import copyreg
import functools
from typing import Any

import numpy as np

from interfaces.messages import EpisodeStart
from runtime.recording.draw import circle, planar, yaw_quaternions
from runtime.recording.process import RecorderProcess, RemoteRecording
from runtime.recording.stream import Recording, Stamp
from sim.world import Pose, WorldConfig

ROBOT_COLOUR = (150, 150, 150)
BOX_COLOUR = (230, 120, 20)
GOAL_COLOUR = (40, 180, 60)
WALL_COLOUR = (90, 90, 90)
FLOOR_COLOUR = (120, 100, 60, 60)
LINE = 0.015
"""Line radius (m) of drawn outlines."""


class SimRecorder:
    """Logs the true walls, floor, goal, box and robot of one simulated world.

    :meth:`goal` and :meth:`poses` take plain data; :meth:`on_tick` and :meth:`on_episode`
    are the hooks of ``sim.base_node.SimBaseRecorder``.
    """

    def __init__(self, recording: Recording, config: WorldConfig | None = None) -> None:
        self._recording = recording
        self._config = config or WorldConfig()
        self._poses = recording.channel(self._render_poses, counters=False)
        self._goal_due = False
        if recording.enabled:
            self._log_static(recording.sdk)

    def _log_static(self, rr: Any) -> None:
        c = self._config
        w, h = c.room_width, c.room_height
        self._recording.static(
            "world/truth/walls",
            rr.LineStrips3D(
                [planar([0.0, w, w, 0.0, 0.0], [0.0, 0.0, h, h, 0.0])],
                radii=2 * LINE,
                colors=[WALL_COLOUR],
            ),
        )
        if c.floor_patches:
            patches = c.floor_patches
            self._recording.static(
                "world/truth/floor",
                rr.Boxes3D(
                    centers=planar(
                        [(p.x_min + p.x_max) / 2 for p in patches],
                        [(p.y_min + p.y_max) / 2 for p in patches],
                        -0.01,
                    ),
                    half_sizes=[
                        ((p.x_max - p.x_min) / 2, (p.y_max - p.y_min) / 2, 0.005) for p in patches
                    ],
                    colors=[FLOOR_COLOUR],
                    fill_mode="solid",
                    labels=["uneven floor"] * len(patches),
                    show_labels=False,
                ),
            )
        self._recording.static(
            "world/truth/robot", rr.Points3D.from_fields(radii=c.robot_radius, colors=ROBOT_COLOUR)
        )
        self._recording.static(
            "world/truth/robot/heading", rr.Arrows3D.from_fields(colors=ROBOT_COLOUR, radii=LINE)
        )
        half = c.box_side / 2
        self._recording.static(
            "world/truth/box",
            rr.Boxes3D.from_fields(half_sizes=[(half, half, half)], colors=BOX_COLOUR),
        )

    def goal(self, t: float, goal: tuple[float, float]) -> None:
        """The goal area (centre in m) of the episode starting at simulated time ``t`` (s)."""
        if not self._recording.enabled:
            return
        rr = self._recording.sdk
        outline = circle(goal[0], goal[1], self._config.goal_radius)
        self._recording.log("world/truth/goal", Stamp(t), lambda: [rr.LineStrips3D(
            [outline], radii=LINE, colors=[GOAL_COLOUR], labels=["goal"])])

    def on_episode(self, start: EpisodeStart) -> None:
        """A new episode (the world was just reset): its goal is logged with the next tick."""
        self._goal_due = True

    def on_tick(self, t: float, robot: Pose, box: Pose, goal: tuple[float, float]) -> None:
        """After a tick: the true poses at its stamp ``t`` (s, the base's run-wide time); the
        goal (centre, m) is drawn at the first tick of an episode."""
        if self._goal_due:
            self._goal_due = False
            self.goal(t, goal)
        self.poses(t, robot, box)

    def poses(self, t: float, robot: Pose, box: Pose) -> None:
        """The true robot and box poses after the tick ending at simulated time ``t`` (s)."""
        self._poses.append(Stamp(t), (robot, box))  # immutable: taken apart at flush

    def _render_poses(self, rows: list[tuple[Pose, Pose]]) -> list[tuple[str, Any]]:
        rr = self._recording.sdk
        rx, ry, rth, bx, by, bth = np.asarray(
            [(r.x, r.y, r.theta, b.x, b.y, b.theta) for r, b in rows], dtype=np.float64
        ).T
        robot = planar(rx, ry)
        heading = planar(self._config.robot_radius * np.cos(rth), self._config.robot_radius
                         * np.sin(rth))
        half = self._config.box_side / 2
        return [
            ("world/truth/robot", rr.Points3D.columns(positions=robot)),
            ("world/truth/robot/heading", rr.Arrows3D.columns(origins=robot, vectors=heading)),
            (
                "world/truth/box",
                rr.Boxes3D.columns(centers=planar(bx, by, half), quaternions=yaw_quaternions(bth)),
            ),
        ]


def _pose_reduced(pose: Pose) -> tuple[type[Pose], tuple[float, float, float]]:
    return Pose, (pose.x, pose.y, pose.theta)


copyreg.pickle(Pose, _pose_reduced)  # a slotted dataclass pickles ~4x slower by default: two
# poses go to the recorder process every tick


class SimRecorderClient:
    """The hooks of ``sim.base_node.SimBaseRecorder`` as the base calls them, each queued for
    a :class:`SimRecorder` in a recorder process (the arguments are immutable)."""

    def __init__(self, process: RecorderProcess) -> None:
        self._process = process

    def on_tick(self, t: float, robot: Pose, box: Pose, goal: tuple[float, float]) -> None:
        self._process.call("on_tick", t, robot, box, goal)

    def on_episode(self, start: EpisodeStart) -> None:
        self._process.call("on_episode", start)


def sim_recorder(recording: RemoteRecording, config: WorldConfig) -> SimRecorderClient | None:
    """The base's recorder of the world ``config`` into ``recording`` (None when it is off)."""
    if not recording.enabled:
        return None
    return SimRecorderClient(recording.start(functools.partial(SimRecorder, config=config)))
