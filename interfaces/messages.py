"""Typed messages: the fixed contract every node speaks (Player's idea of an interface).

Units are SI throughout: metres, radians, seconds, metres per second, radians per second.
Angles are counter-clockwise positive; a bearing is measured from the robot's (or sensor's)
forward axis, left positive. ``stamp`` is the sender's clock in seconds (simulated time in
simulation, the monotonic clock on the robot); ``tick`` is the lockstep tick the sample belongs
to (0 in real-time mode, where it only counts samples).

Every message is a frozen ``msgspec.Struct`` with a ``tag`` so a sample on the wrong key is
refused by type, not misread. Encoding and validation live in :mod:`interfaces.codec`.
"""

from __future__ import annotations

from typing import Literal

import msgspec

N_SONARS = 16
"""Sonars in the ring (the paper's robot)."""


class Message(msgspec.Struct, frozen=True, tag=True, forbid_unknown_fields=True):
    """Base of every message; ``tag=True`` writes the class name into the encoding."""


class CmdVel(Message, frozen=True, omit_defaults=True):
    """Velocity command to the base: forward speed (m/s) and yaw rate (rad/s).

    ``scan_next`` (lockstep only): whether the simulator's sample of the next tick must hold a
    sonar scan. A lockstep controller knows after answering a tick whether the task reads the
    sonars at the next one (``BoxPushTask.needs_sonar``); False lets the simulator skip that
    tick's ray casting (most of its work per tick). Real-time bases and drivers ignore it:
    real sonars publish at their own rate and the controller uses what it needs. The default,
    True, is what every command meant before the field existed (a scan every tick), and
    fields at their default are left off the wire (``omit_defaults``), so a command that
    does not ask to skip a scan encodes as before and older nodes read it.
    """

    linear: float
    angular: float
    tick: int = 0
    stamp: float = 0.0
    scan_next: bool = True


class Odometry(Message, frozen=True):
    """The base's dead-reckoned pose (m, m, rad) in its odometry frame and its velocity."""

    x: float
    y: float
    theta: float
    linear: float
    angular: float
    stamp: float
    tick: int = 0


class SonarScan(Message, frozen=True):
    """One complete ring scan: ``ranges`` (m) and ``ages`` (s since each sonar's reading).

    A sonar that saw nothing within its range reports ``max_range``; a sonar whose reading is
    stale (older than the driver's limit) is flagged in ``valid`` and must not be used.
    """

    ranges: list[float]
    ages: list[float]
    valid: list[bool]
    max_range: float
    stamp: float
    tick: int = 0


class SonarGeometry(Message, frozen=True):
    """Where each sonar looks: mounting angle (rad, robot frame), beam width (rad), range (m)."""

    angles: list[float]
    beam_width: float
    min_range: float
    max_range: float


BlobColour = Literal["box", "goal"]


class Blob(Message, frozen=True):
    """A colour blob seen by the camera (Player blobfinder-like).

    ``bearing`` (rad) from the camera axis, left positive; ``size`` the apparent width (rad);
    ``range`` (m) estimated from apparent size and the object's known width.
    """

    colour: BlobColour
    bearing: float
    size: float
    range: float


class BlobList(Message, frozen=True):
    """All blobs of one camera frame (possibly none)."""

    blobs: list[Blob]
    stamp: float
    tick: int = 0


class EStop(Message, frozen=True):
    """Emergency stop: while ``engaged`` the base holds zero velocity whatever it is sent."""

    engaged: bool
    reason: str = ""
    stamp: float = 0.0


class Fault(Message, frozen=True):
    """A driver's fault report (e.g. an axis error); ``active`` False clears it."""

    source: str
    message: str
    active: bool
    stamp: float = 0.0


class ControllerState(Message, frozen=True):
    """What the controller is doing: sub-task, discrete state, chosen action, counters."""

    subtask: str
    state: int
    action: int
    episode: int
    step: int
    paused: bool
    reason: str
    stamp: float
    tick: int = 0


class SimClock(Message, frozen=True):
    """Simulated time published by the simulator: tick number and time (s)."""

    tick: int
    t: float


class SimTruth(Message, frozen=True):
    """The simulator's ground truth after ``tick`` (world frame, m and rad).

    Only the simulator knows it: in simulation it, not the controller's estimate, decides
    whether an episode succeeded (``box_in_goal``); viewers draw the true poses from it.
    """

    episode: int
    tick: int
    box_in_goal: bool
    robot_x: float
    robot_y: float
    robot_theta: float
    box_x: float
    box_y: float
    box_theta: float
    stamp: float


class SimFrame(Message, frozen=True):
    """Lockstep only: everything the simulated base senses at ``tick``, as one sample.

    A lockstep controller answers a tick once all of its sensor samples are in; sent apart,
    each would be one more hand-over from Zenoh's thread to the controller's loop on the
    critical path of every tick (as simulators with a lockstep mode do, e.g. PX4's SITL with
    one sensor message per step). Its parts are exactly the samples the base also publishes
    on their own keys (odometry, sonar, blobs, truth).

    ``sonar`` is None when the command that stepped to this tick said the controller will not
    read it (:attr:`CmdVel.scan_next` False): the simulator scans on demand. A frame from a
    base that predates the field always holds a scan, and a base sends None only to a
    controller that asked for it, so both old and new nodes read what they receive.
    """

    tick: int
    odom: Odometry
    sonar: SonarScan | None
    blobs: BlobList
    truth: SimTruth


class EpisodeRequest(Message, frozen=True):
    """Ask the simulator to end its current episode and start ``episode`` (a query payload).

    ``reason`` says why the previous one ended (e.g. ``"goal"``, ``"limit"``,
    ``"interrupted"``, ``"start"``).
    """

    episode: int
    reason: str
    stamp: float = 0.0


class EpisodeStart(Message, frozen=True):
    """The simulator's answer to an :class:`EpisodeRequest`: the new episode has started.

    ``tick`` is the first tick of the new episode; ``previous_box_in_goal`` is the truth at
    the end of the episode just ended.
    """

    episode: int
    scenario: str
    tick: int
    previous_box_in_goal: bool
    stamp: float = 0.0


class NodeStatus(Message, frozen=True):
    """A node's health, published about once a second: what it is doing and the samples it
    dropped as malformed, per key (never acted on)."""

    node: str
    state: str
    dropped: dict[str, int]
    stamp: float
