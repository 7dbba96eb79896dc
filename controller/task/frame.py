"""The task frame of SPEC eq. 6: box at the origin, goal on the +x axis.

The paper writes the transform with inconsistent signs; SPEC.md resolves them as the geometry
its Fig. 8 draws: ``dtheta = -atan2(y_goal - y_box, x_goal - x_box)``, a point ``p`` maps to
``R(dtheta) (p - p_box)`` and a heading ``theta`` maps to ``theta + dtheta``. Any frame works
as input (world or odometry) as long as box, goal and robot are given in the same one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MIN_SEPARATION = 1e-6
"""Box and goal closer than this (m) define no goal direction."""


def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class TaskFrame:
    """The rigid transform into the task frame, built from box and goal positions (m)."""

    box_x: float
    box_y: float
    dtheta: float
    """Rotation (rad) taking the box-to-goal direction onto +x."""

    @classmethod
    def from_points(cls, box: tuple[float, float], goal: tuple[float, float]) -> TaskFrame:
        """The frame for a box at ``box`` and a goal at ``goal`` (both (x, y) in metres)."""
        values = (*box, *goal)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"box {box} and goal {goal} must be finite")
        dx, dy = goal[0] - box[0], goal[1] - box[1]
        if math.hypot(dx, dy) < MIN_SEPARATION:
            raise ValueError(f"box {box} and goal {goal} coincide: no goal direction")
        return cls(box_x=float(box[0]), box_y=float(box[1]), dtheta=-math.atan2(dy, dx))

    def point(self, x: float, y: float) -> tuple[float, float]:
        """The task-frame coordinates (m) of the point (x, y)."""
        px, py = x - self.box_x, y - self.box_y
        c, s = math.cos(self.dtheta), math.sin(self.dtheta)
        return c * px - s * py, s * px + c * py

    def heading(self, theta: float) -> float:
        """The task-frame heading (rad, in [-pi, pi)) of a heading ``theta``."""
        return wrap_angle(theta + self.dtheta)

    def pose(self, x: float, y: float, theta: float) -> tuple[float, float, float]:
        """A pose (m, m, rad) in the task frame."""
        tx, ty = self.point(x, y)
        return tx, ty, self.heading(theta)

    def inverse_point(self, tx: float, ty: float) -> tuple[float, float]:
        """The point (m) whose task-frame coordinates are (tx, ty): undoes :meth:`point`."""
        c, s = math.cos(self.dtheta), math.sin(self.dtheta)
        return c * tx + s * ty + self.box_x, -s * tx + c * ty + self.box_y

    def inverse_heading(self, heading: float) -> float:
        """The heading (rad, in [-pi, pi)) whose task-frame heading is ``heading``."""
        return wrap_angle(heading - self.dtheta)
