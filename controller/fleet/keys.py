"""Key expressions of fleet sharing, beside the robot's own: ``sspql/@v1/<robot>/fleet/...``.

Kept apart from the contract's other keys (``interfaces.keys``) so that the router's ACL can
grant them to fleet members' credentials only (:mod:`controller.fleet.acl`): a sensor or a
viewer may read the contract's readings, never publish a transition.
"""

from __future__ import annotations

from interfaces.keys import PREFIX, Keys, check_name

TRANSITIONS_ALL = f"{PREFIX}/*/fleet/transitions"
"""Selector of every robot's transition batches."""

SNAPSHOT_ALL = f"{PREFIX}/*/fleet/snapshot"
"""Selector of every member's snapshot queryable."""


def transitions(robot: str) -> str:
    """Where the controller of ``robot`` publishes its :class:`~.messages.TransitionBatch`."""
    return f"{Keys(robot).root}/fleet/transitions"


def snapshot(robot: str) -> str:
    """Queryable of ``robot``'s controller: replies with its :class:`~.messages.Snapshot`."""
    return f"{Keys(robot).root}/fleet/snapshot"


def robot_of(key: str) -> str:
    """The robot chunk of a fleet key (ValueError when ``key`` is not one)."""
    head = f"{PREFIX}/"
    parts = key[len(head):].split("/") if key.startswith(head) else []
    if len(parts) != 3 or parts[1] != "fleet":
        raise ValueError(f"{key!r} is not a fleet key under {head!r}")
    return check_name("robot name", parts[0])
