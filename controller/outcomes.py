"""How an episode of the whole task ended: the same words in ``sspql sim`` (the controller's
episode records) and ``sspql inprocess``.

The task never sees the truth, so "the box is in the goal" has two readings: the simulator's
truth (:data:`GOAL`) and the task's own belief from its estimates (:data:`BELIEVED`). An
episode ends at the first of: the truth sees the box in the goal, the task believes it is
there, the tick limit. On the robot there is no truth to ask: every episode the task finishes
ends :data:`BELIEVED` and counts as a success.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

GOAL = "in goal"
BELIEVED = "believed in goal"
LIMIT = "tick limit"
INTERRUPTED = "interrupted"

OUTCOMES = {
    GOAL: "the box is truly in the goal (the simulator's truth says so)",
    BELIEVED: "the task believed the box in the goal and stopped; in the simulator the truth "
    "says not",
    LIMIT: "the episode ran out of control ticks",
    INTERRUPTED: "cut short by a pause or a stop of the controller: not a learning result",
}
"""Each outcome and what it means."""


PUSH_OUTCOMES = {
    "in goal": "the box truly reached the goal during the push",
    "believed": "the push's check believed the box in the goal and ended the episode",
    "failed": "the push drove and failed (overshoot, stall, lost box, goal seen elsewhere)",
    "staged": "a long push stopped part-way to sight the goal again (not an attempt)",
    "refused": "the push did not start: the goal's estimate was too stale, or the robot was "
    "not behind the box (not an attempt)",
    "cut": "the episode's end cut the push (the tick limit, a pause)",
}
"""How a push can end. The push success per attempt is "in goal" over the pushes that drove
towards the goal: "in goal", "believed" and "failed"."""

_PUSH_ENDS = {"goal": "believed", "failed": "failed", "staged": "staged", "interrupted": "cut"}


def push_outcome(subtask_outcome: str, *, refused: bool) -> str:
    """The push outcome of a push sub-task episode that ended ``subtask_outcome`` ("goal",
    "failed", "staged", "interrupted"); ``refused``: it never drove."""
    return "refused" if refused else _PUSH_ENDS[subtask_outcome]


def settle_pushes(pushes: list[str], *, success: bool) -> None:
    """At an episode's end: the push that ended it by getting the box truly in ("cut" by the
    end, or "believed" at the same tick) counts as "in goal"."""
    if success and pushes and pushes[-1] in ("cut", "believed"):
        pushes[-1] = "in goal"


def push_line(pushes: Iterable[str]) -> str:
    """One line: how the pushes ended and the success per attempt."""
    counts = Counter(pushes)
    attempts = counts["in goal"] + counts["believed"] + counts["failed"]
    rate = f" ({counts['in goal'] / attempts:.0%})" if attempts else ""
    return (
        f"pushes: {counts['in goal']} of {attempts} attempts got the box in{rate}; "
        f"{counts['staged']} staged, {counts['refused']} refused (a stale goal, or the robot "
        "not behind the box), "
        f"{counts['cut']} cut by the episode's end"
    )
