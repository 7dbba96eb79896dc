"""The ``[fleet]`` section of a deployment: who shares transitions with whom, and how."""

from __future__ import annotations

import msgspec

from interfaces.keys import check_name
from runtime.validation import check_positive

SHARED_SUBTASKS = ("approach", "turn")
"""The learned sub-tasks whose transitions a fleet can share (their order is their wire id)."""

MAX_BATCH = 512
"""Most transitions one batch may carry (a bigger one is refused as malformed)."""


class FleetConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One fleet. ``members``: the robot names (key chunks) whose controllers share; this
    controller's robot must be one of them, and a transition from any other name is dropped.
    ``batch``: transitions per message at most; ``flush_s``: longest a journaled transition
    waits before it is sent (s; an episode lasts tens of seconds, and fewer, fuller batches
    cost fewer bytes and fsyncs). ``snapshot_timeout_s``: how long a joining member waits for
    the others' snapshots of counts. Every ``absorb_every_s`` (s) the controller loop learns
    up to about ``absorb_max`` received transitions at once, in one ledger and one journal
    transaction: absorbing costs about 0.2 ms of CPU per transition (the learner's update and
    its replans) plus two fsyncs per round, so few rounds touch few control ticks (at 0.5 s,
    under 1% of lockstep ticks: the loop's p99 stays; the capacity is ``absorb_max /
    absorb_every_s`` transitions/s). On a real-time robot (10-20 ticks/s) each round delays
    one sample's command by its length: smaller, more frequent rounds suit it better.
    ``stats_file``: where the member writes what it sent, absorbed and dropped when it stops
    ('' : nowhere)."""

    name: str = "fleet"
    members: tuple[str, ...] = ()
    batch: int = 64
    flush_s: float = 0.5
    snapshot_timeout_s: float = 2.0
    absorb_every_s: float = 0.5
    absorb_max: int = 256
    subtasks: tuple[str, ...] = SHARED_SUBTASKS
    stats_file: str = ""

    def __post_init__(self) -> None:
        check_name("FleetConfig.name", self.name)
        for member in self.members:
            check_name("FleetConfig.members", member)
        if len(set(self.members)) != len(self.members):
            raise ValueError(f"FleetConfig.members lists a robot twice: {list(self.members)}")
        if not 1 <= self.batch <= MAX_BATCH:
            raise ValueError(f"FleetConfig.batch must be in 1..{MAX_BATCH}, got {self.batch}")
        check_positive("FleetConfig.flush_s", self.flush_s)
        check_positive("FleetConfig.snapshot_timeout_s", self.snapshot_timeout_s)
        check_positive("FleetConfig.absorb_every_s", self.absorb_every_s)
        if self.absorb_max < 1:
            raise ValueError(f"FleetConfig.absorb_max must be >= 1, got {self.absorb_max}")
        unknown = [s for s in self.subtasks if s not in SHARED_SUBTASKS]
        if unknown or not self.subtasks:
            raise ValueError(f"FleetConfig.subtasks must name some of {list(SHARED_SUBTASKS)}, "
                             f"got {list(self.subtasks)}")

    def check_member(self, robot: str) -> None:
        """ValueError unless ``robot`` is a member of this fleet."""
        if robot not in self.members:
            raise ValueError(f"robot {robot!r} is not a member of fleet {self.name!r} "
                             f"(members: {', '.join(self.members) or 'none'})")

