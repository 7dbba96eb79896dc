"""What fleet members say to each other, and the checks every received message must pass.

Encoded as msgpack arrays (``array_like``: no field names on the wire, so a transition costs
about 17 bytes), versioned by their first element: a member of another contract version is
refused by decoding, never misread. A message that fails :func:`batch_problem` or
:func:`snapshot_problem` is counted and dropped whole; nothing of it is learned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import msgspec

from controller.fleet.config import MAX_BATCH, SHARED_SUBTASKS, FleetConfig

VERSION = 1
"""Version of the fleet messages (the first element of each)."""

T = TypeVar("T")

MAX_MESSAGE_BYTES = 4 * 1024 * 1024
"""Largest fleet message accepted (a snapshot of every member's counts fits many times)."""


class SharedStep(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """One transition: the sub-task (its index in ``SHARED_SUBTASKS``), ``s``, ``a``, the
    reward, ``s'`` and whether ``s'`` ended the sub-task episode by its rules."""

    subtask: int
    s: int
    a: int
    r: float
    s_next: int
    terminated: bool


class TransitionBatch(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """Consecutive transitions of ``member``, numbered ``first_seq``, ``first_seq + 1``, ...
    (a member's numbers run 1, 2, 3, ... over its whole life, across restarts)."""

    version: int
    fleet: str
    member: str
    first_seq: int
    steps: list[SharedStep]


class CountRow(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """``n`` transitions ``s --a--> s_next`` of one sub-task, their reward sum and how many
    terminated."""

    subtask: int
    s: int
    a: int
    s_next: int
    n: int
    reward_sum: float
    terminated: int


class OriginCounts(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """Every transition of ``origin`` numbered 1..``high``, as counts."""

    origin: str
    high: int
    rows: list[CountRow]


class Snapshot(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """What ``member`` holds of each origin's transitions (itself included): a late joiner
    takes, per origin, the snapshot with the highest ``high`` and learns the difference."""

    version: int
    fleet: str
    member: str
    origins: list[OriginCounts]


@dataclass(frozen=True, slots=True)
class Spaces:
    """States of each shared sub-task (in ``SHARED_SUBTASKS`` order) and the actions."""

    n_states: tuple[int, ...]
    n_actions: int

    def problem(self, subtask: int, s: int, a: int, s_next: int) -> str | None:
        """Why these indices are out of range, or None."""
        if not 0 <= subtask < len(self.n_states):
            return f"sub-task {subtask} is not one of 0..{len(self.n_states) - 1}"
        n = self.n_states[subtask]
        if not 0 <= s < n or not 0 <= s_next < n:
            return f"state {s} -> {s_next} outside 0..{n - 1} of {SHARED_SUBTASKS[subtask]}"
        if not 0 <= a < self.n_actions:
            return f"action {a} outside 0..{self.n_actions - 1}"
        return None


_encoder = msgspec.msgpack.Encoder()
_batch_decoder = msgspec.msgpack.Decoder(TransitionBatch)
_snapshot_decoder = msgspec.msgpack.Decoder(Snapshot)


def encode(message: TransitionBatch | Snapshot) -> bytes:
    """The message's msgpack bytes."""
    return _encoder.encode(message)


def decode_batch(payload: bytes) -> TransitionBatch:
    """A batch from the wire (ValueError saying why it is not one)."""
    return _decode(payload, _batch_decoder)


def decode_snapshot(payload: bytes) -> Snapshot:
    """A snapshot from the wire (ValueError saying why it is not one)."""
    return _decode(payload, _snapshot_decoder)


def _decode(payload: bytes, decoder: msgspec.msgpack.Decoder[T]) -> T:
    if len(payload) > MAX_MESSAGE_BYTES:
        raise ValueError(f"{len(payload)} bytes exceed {MAX_MESSAGE_BYTES}")
    try:
        return decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as error:
        raise ValueError(f"not a fleet message of version {VERSION}: {error}") from None


def _header_problem(version: int, fleet_name: str, member: str, fleet: FleetConfig,
                    sender: str) -> str | None:
    if version != VERSION:
        return f"version {version}, this member reads {VERSION}"
    if fleet_name != fleet.name:
        return f"fleet {fleet_name!r}, not {fleet.name!r}"
    if member not in fleet.members:
        return f"{member!r} is not a member of fleet {fleet.name!r}"
    if member != sender:
        return f"{member!r} speaking under {sender!r}'s key"
    return None


def batch_problem(batch: TransitionBatch, fleet: FleetConfig, spaces: Spaces,
                  sender: str) -> str | None:
    """Why ``batch``, received on ``sender``'s key, must be dropped, or None when it is sound:
    the right version and fleet, a known member speaking under its own key, numbers from 1, at
    most ``MAX_BATCH`` steps, every index in range and every reward finite."""
    problem = _header_problem(batch.version, batch.fleet, batch.member, fleet, sender)
    if problem:
        return problem
    if batch.first_seq < 1:
        return f"first sequence number {batch.first_seq} < 1"
    if not 1 <= len(batch.steps) <= MAX_BATCH:
        return f"{len(batch.steps)} steps, expected 1..{MAX_BATCH}"
    for step in batch.steps:
        problem = spaces.problem(step.subtask, step.s, step.a, step.s_next)
        if problem:
            return problem
        if not math.isfinite(step.r):
            return f"reward {step.r} is not finite"
    return None


def snapshot_problem(snapshot: Snapshot, fleet: FleetConfig, spaces: Spaces,
                     sender: str) -> str | None:
    """Why ``snapshot`` must be dropped, or None: a sound header, every origin a member once,
    every row in range with ``1 <= n``, ``0 <= terminated <= n``, a finite reward sum, and each
    origin's counts adding up to exactly its ``high`` transitions."""
    problem = _header_problem(snapshot.version, snapshot.fleet, snapshot.member, fleet, sender)
    if problem:
        return problem
    origins = [o.origin for o in snapshot.origins]
    if len(set(origins)) != len(origins):
        return "an origin appears twice"
    for origin in snapshot.origins:
        if origin.origin not in fleet.members:
            return f"origin {origin.origin!r} is not a member of fleet {fleet.name!r}"
        problem = rows_problem(origin.rows, spaces)
        if problem:
            return f"{origin.origin}: {problem}"
        total = sum(row.n for row in origin.rows)
        if total != origin.high:
            return f"{origin.origin}: counts add up to {total}, not its {origin.high} transitions"
    return None


def rows_problem(rows: Sequence[CountRow], spaces: Spaces) -> str | None:
    """Why these count rows are unsound, or None."""
    for row in rows:
        problem = spaces.problem(row.subtask, row.s, row.a, row.s_next)
        if problem:
            return problem
        if row.n < 1 or not 0 <= row.terminated <= row.n:
            return f"count {row.n} with {row.terminated} terminations"
        if not math.isfinite(row.reward_sum):
            return f"reward sum {row.reward_sum} is not finite"
    return None
