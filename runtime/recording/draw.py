"""Drawing helpers shared by the recorders: points, rotations and outlines in the 3D views."""

from __future__ import annotations

from typing import Any

import numpy as np


def planar(x: Any, y: Any, z: float = 0.0) -> np.ndarray:
    """(n, 3) float32 points at height ``z`` (m) from arrays of x and y (the views are 3D)."""
    x = np.asarray(x, dtype=np.float32)
    return np.stack([x, np.asarray(y, dtype=np.float32), np.full_like(x, z)], axis=-1)


def yaw_quaternions(theta: Any) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) of rotations by ``theta`` (rad) about +z."""
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1).astype(np.float32)


def circle(x: float, y: float, radius: float, points: int = 33) -> np.ndarray:
    """A closed polygon (points, 3) approximating a circle of ``radius`` (m) around (x, y)."""
    angles = np.linspace(0.0, 2.0 * np.pi, points)
    return planar(x + radius * np.cos(angles), y + radius * np.sin(angles))
