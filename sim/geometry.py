"""Plane geometry of the world: angles, the box square, ray casting and disc contacts.

Pure-Python float math (no numpy): these functions run inside every simulator tick and every
sensor ray, where numpy's per-call overhead would dominate. Units are metres and radians.
"""

from __future__ import annotations

import math
from typing import NamedTuple

TAU = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped into [-pi, pi)."""
    return (angle + math.pi) % TAU - math.pi


class Square(NamedTuple):
    """A square at centre (x, y) rotated by theta, with its trigonometry precomputed."""

    x: float
    y: float
    cos: float
    sin: float
    half: float

    @classmethod
    def at(cls, x: float, y: float, theta: float, side: float) -> Square:
        """The square of edge ``side`` (m) centred at (x, y), rotated by ``theta`` (rad)."""
        return cls(x, y, math.cos(theta), math.sin(theta), 0.5 * side)

    def to_local(self, px: float, py: float) -> tuple[float, float]:
        """World point (px, py) in the square's frame (origin at its centre, axes along edges)."""
        dx, dy = px - self.x, py - self.y
        return self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy

    def to_world(self, lx: float, ly: float) -> tuple[float, float]:
        """Point (lx, ly) of the square's frame in world coordinates."""
        return self.x + self.cos * lx - self.sin * ly, self.y + self.sin * lx + self.cos * ly

    def corners(self) -> tuple[tuple[float, float], ...]:
        """The four corners in world coordinates, counter-clockwise: :meth:`to_world` of
        (h, h), (-h, h), (-h, -h) and (h, -h), with its products shared (``c * -h`` is
        ``-(c * h)`` and ``a + -b`` is ``a - b`` exactly)."""
        x, y, c, s, h = self
        ch, sh = c * h, s * h
        return (
            (x + ch - sh, y + sh + ch),
            (x - ch - sh, y - sh + ch),
            (x - ch + sh, y - sh - ch),
            (x + ch + sh, y + sh - ch),
        )


class Contact(NamedTuple):
    """Overlap of a disc with a square: ``depth`` (m) along the unit normal (nx, ny), which
    points from the square towards the disc centre; (px, py) is the touched surface point."""

    depth: float
    nx: float
    ny: float
    px: float
    py: float


def disc_square_contact(cx: float, cy: float, radius: float, square: Square) -> Contact | None:
    """How far the disc at (cx, cy) of ``radius`` (m) overlaps ``square``; None when apart.

    A disc centre inside the square is pushed out through the nearest edge.
    """
    lx, ly = square.to_local(cx, cy)
    h = square.half
    qx = min(max(lx, -h), h)
    qy = min(max(ly, -h), h)
    ex, ey = lx - qx, ly - qy
    d2 = ex * ex + ey * ey
    if d2 >= radius * radius:
        return None
    if d2 > 1e-18:
        d = math.sqrt(d2)
        nlx, nly, depth = ex / d, ey / d, radius - d
    elif h - abs(lx) < h - abs(ly):
        nlx, nly, depth = math.copysign(1.0, lx), 0.0, radius + h - abs(lx)
        qx = math.copysign(h, lx)
    else:
        nlx, nly, depth = 0.0, math.copysign(1.0, ly), radius + h - abs(ly)
        qy = math.copysign(h, ly)
    px, py = square.to_world(qx, qy)
    nx = square.cos * nlx - square.sin * nly
    ny = square.sin * nlx + square.cos * nly
    return Contact(depth, nx, ny, px, py)


def ray_to_room(ox: float, oy: float, dx: float, dy: float, width: float, height: float) -> float:
    """Distance (m) from (ox, oy) inside the room [0, width] x [0, height] to the first wall
    along the unit direction (dx, dy)."""
    t = math.inf
    if dx > 0.0:
        t = (width - ox) / dx
    elif dx < 0.0:
        t = -ox / dx
    if dy > 0.0:
        t = min(t, (height - oy) / dy)
    elif dy < 0.0:
        t = min(t, -oy / dy)
    return max(t, 0.0)


def ray_to_square(ox: float, oy: float, dx: float, dy: float, square: Square) -> float:
    """Distance (m) from (ox, oy) along the unit direction (dx, dy) to ``square``'s boundary;
    ``inf`` when the ray misses, 0 when the origin is inside (slab method in the square frame,
    after a cheap rejection of rays that miss the square's circumscribed circle)."""
    vx, vy = square.x - ox, square.y - oy
    along = vx * dx + vy * dy
    reach2 = 2.0 * square.half * square.half
    distance2 = vx * vx + vy * vy
    if distance2 - along * along > reach2 or (along < 0.0 and distance2 > reach2):
        return math.inf
    lx, ly = square.to_local(ox, oy)
    ldx = square.cos * dx + square.sin * dy
    ldy = -square.sin * dx + square.cos * dy
    h = square.half
    t_near, t_far = -math.inf, math.inf
    for p, d in ((lx, ldx), (ly, ldy)):
        if abs(d) < 1e-12:
            if abs(p) > h:
                return math.inf
            continue
        t1, t2 = (-h - p) / d, (h - p) / d
        if t1 > t2:
            t1, t2 = t2, t1
        t_near, t_far = max(t_near, t1), min(t_far, t2)
        if t_near > t_far:
            return math.inf
    if t_far < 0.0:
        return math.inf
    return max(t_near, 0.0)


def square_angular_extent(ox: float, oy: float, square: Square) -> tuple[float, float] | None:
    """Bearings (rad, world frame) of the right and left edges of ``square`` seen from
    (ox, oy), as ``(right, left)`` with ``left - right`` its apparent width in [0, pi);
    None when the viewpoint is inside the square."""
    lx, ly = square.to_local(ox, oy)
    if abs(lx) <= square.half and abs(ly) <= square.half:
        return None
    centre = math.atan2(square.y - oy, square.x - ox)
    offsets = [wrap_angle(math.atan2(y - oy, x - ox) - centre) for x, y in square.corners()]
    return centre + min(offsets), centre + max(offsets)
