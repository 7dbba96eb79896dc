"""Key expressions of every topic, defined once: ``sspql/@v1/<robot>/<topic>``.

The ``@v1`` chunk versions the message contract (a verbatim chunk in Zenoh: ``*`` and ``**``
never match it, so a wildcard subscriber of one version never sees another's samples); the
robot name scopes a fleet sharing one Zenoh network. Nodes build their keys from
:class:`Keys` only, never by string formatting of their own.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "sspql/@v1"
"""Root of every key of this contract version."""

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
"""A robot, node or source name: one key chunk, no wildcards, separators or verbatim marks."""


def check_name(what: str, name: str) -> str:
    """Return ``name`` if it is a valid single key chunk, else raise ValueError naming ``what``."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(
            f"{what} {name!r} must be letters, digits, '_', '-' or '.' "
            "(not starting with '-' or '.')"
        )
    return name


@dataclass(frozen=True, slots=True)
class Keys:
    """All key expressions of one robot (``robot`` is a single key chunk, e.g. ``"sim"``)."""

    robot: str = "sim"

    def __post_init__(self) -> None:
        check_name("robot name", self.robot)

    @property
    def root(self) -> str:
        """``sspql/@v1/<robot>``: every key below belongs to this robot."""
        return f"{PREFIX}/{self.robot}"

    # -- driver side: the base (position2d), sonar ring and camera (blobfinder) interfaces --
    @property
    def cmd_vel(self) -> str:
        """:class:`~interfaces.messages.CmdVel` from the controller to the base."""
        return f"{self.root}/base/cmd_vel"

    @property
    def odom(self) -> str:
        """:class:`~interfaces.messages.Odometry` from the base."""
        return f"{self.root}/base/odom"

    @property
    def sonar_ranges(self) -> str:
        """:class:`~interfaces.messages.SonarScan` from the sonar ring."""
        return f"{self.root}/sonar/ranges"

    @property
    def sonar_geometry(self) -> str:
        """Queryable: replies with the ring's :class:`~interfaces.messages.SonarGeometry`."""
        return f"{self.root}/sonar/geometry"

    @property
    def camera_blobs(self) -> str:
        """:class:`~interfaces.messages.BlobList` from the camera."""
        return f"{self.root}/camera/blobs"

    @property
    def estop(self) -> str:
        """:class:`~interfaces.messages.EStop` from anyone to every actuator driver."""
        return f"{self.root}/estop"

    def fault(self, source: str) -> str:
        """:class:`~interfaces.messages.Fault` reports of the driver ``source``."""
        return f"{self.root}/fault/{check_name('fault source', source)}"

    @property
    def faults(self) -> str:
        """Selector of every driver's fault reports."""
        return f"{self.root}/fault/*"

    # -- controller and simulator --
    @property
    def controller_state(self) -> str:
        """:class:`~interfaces.messages.ControllerState` from the controller."""
        return f"{self.root}/controller/state"

    @property
    def sim_clock(self) -> str:
        """:class:`~interfaces.messages.SimClock` from the simulator, once per tick."""
        return f"{self.root}/sim/clock"

    @property
    def sim_truth(self) -> str:
        """:class:`~interfaces.messages.SimTruth` from the simulator, once per tick."""
        return f"{self.root}/sim/truth"

    @property
    def sim_frame(self) -> str:
        """:class:`~interfaces.messages.SimFrame` from a lockstep simulator, once per tick."""
        return f"{self.root}/sim/frame"

    @property
    def sim_reset(self) -> str:
        """Queryable of the simulator: an :class:`~interfaces.messages.EpisodeRequest` ends the
        current episode and starts the next; the reply is an
        :class:`~interfaces.messages.EpisodeStart`."""
        return f"{self.root}/sim/reset"

    def status(self, node: str) -> str:
        """:class:`~interfaces.messages.NodeStatus` of the node named ``node``."""
        return f"{self.root}/status/{check_name('node name', node)}"

    # -- liveliness --
    def alive(self, node: str) -> str:
        """The liveliness token of the node named ``node`` (held while the node runs)."""
        return f"{self.root}/alive/{check_name('node name', node)}"

    @property
    def alive_all(self) -> str:
        """Selector of every node's liveliness token."""
        return f"{self.root}/alive/*"

    def node_of(self, alive_key: str) -> str:
        """The node name of a liveliness token key, or ValueError if it is not one of ours."""
        head = f"{self.root}/alive/"
        if not alive_key.startswith(head):
            raise ValueError(f"{alive_key!r} is not a liveliness key under {head!r}")
        return alive_key[len(head) :]
