"""The colour camera's geometry: one pinhole model for the simulated camera and the real one.

:mod:`sim.sensors` and :mod:`sim.render` use it for what the simulated camera reports and
draws, :mod:`drivers.camera` for what the segmenter reports of a real frame, so a simulated
blob and a segmented frame of the same scene agree by construction (it lives beside the
driver, and the simulator, which may import drivers, uses this one model).

- Columns and bearings: a pinhole camera looking along the robot's heading maps image column
  ``u`` (px, increasing to the right) to the bearing ``atan((centre - u) / focal)`` (rad, left
  positive), ``centre`` being the column of the optical axis and ``focal`` the focal length
  (px), both in the caller's column convention (pixel centres at integers or at half-integers).
- Range from apparent size: an object of known width (m) seen across ``size`` rad is at a
  known distance (m) from the camera to its centre, given its :data:`ObjectShape`.
"""

from __future__ import annotations

import math
from typing import Literal

ObjectShape = Literal["face", "cylinder"]
"""How an object's apparent width gives its range. ``face``: a flat face of the object's width
seen face-on, the object's centre half a width behind it (the square box). ``cylinder``: a
vertical cylinder of that diameter, the same width from every side (the goal marker)."""


def focal_length(columns: float, fov: float) -> float:
    """Focal length (px) of a pinhole camera whose ``columns`` px wide image spans ``fov`` rad."""
    if not columns > 0:
        raise ValueError(f"image width must be positive, got {columns} px")
    if not 0.0 < fov < math.pi:
        raise ValueError(f"field of view must be in (0, pi) rad, got {fov}")
    return 0.5 * columns / math.tan(0.5 * fov)


def field_of_view(columns: float, focal: float) -> float:
    """Horizontal field of view (rad) of a ``columns`` px wide image with focal length ``focal``
    (px): the inverse of :func:`focal_length`."""
    if not (columns > 0 and focal > 0):
        raise ValueError(f"image width and focal length must be positive, got {columns}, {focal}")
    return 2.0 * math.atan(0.5 * columns / focal)


def column_bearing(column: float, *, centre: float, focal: float) -> float:
    """Bearing (rad, left positive) of image column ``column`` (px)."""
    return math.atan2(centre - column, focal)


def bearing_column(bearing: float, *, centre: float, focal: float) -> float:
    """Image column (px) where bearing ``bearing`` (rad, left positive, within +-pi/2) falls:
    the inverse of :func:`column_bearing`."""
    return centre - focal * math.tan(bearing)


def range_from_size(shape: ObjectShape, width: float, size: float) -> float:
    """Distance (m) from the camera to the centre of an object ``width`` m wide that spans
    ``size`` rad in the image (see :data:`ObjectShape`).

    Raises ``ValueError`` for a width that is not positive, a size outside (0, pi) (no object
    looks that wide from outside it) or an unknown shape.
    """
    if not width > 0:
        raise ValueError(f"object width must be positive, got {width} m")
    if not 0.0 < size < math.pi:
        raise ValueError(f"apparent size must be in (0, pi) rad, got {size}")
    half = 0.5 * width
    if shape == "face":
        return half / math.tan(0.5 * size) + half
    if shape == "cylinder":
        return half / math.sin(0.5 * size)
    raise ValueError(f"unknown object shape {shape!r} (known: face, cylinder)")
