"""How an episode of the whole task ended: the same words in ``sspql sim`` (the controller's
episode records) and ``sspql inprocess``.

The task never sees the truth, so "the box is in the goal" has two readings: the simulator's
truth (:data:`GOAL`) and the task's own belief from its estimates (:data:`BELIEVED`). An
episode ends at the first of: the truth sees the box in the goal, the task believes it is
there, the tick limit. On the robot there is no truth to ask: every episode the task finishes
ends :data:`BELIEVED` and counts as a success.
"""

from __future__ import annotations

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
