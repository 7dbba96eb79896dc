"""Input checks shared by the learners: each error names the bad input and its bounds."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

Index = int | np.integer[Any]
"""A state or action index: a Python or NumPy integer."""
Reward = float | np.floating[Any]
"""A reward: a Python or NumPy float (ints are accepted too)."""
Flag = bool | np.bool_
"""A Python or NumPy bool."""


def check_index(name: str, value: object, size: int) -> int:
    """``value`` as an int in ``[0, size)``, or a TypeError/ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    index = int(value)
    if not 0 <= index < size:
        raise ValueError(f"{name} must be in [0, {size}), got {index}")
    return index


def check_count(name: str, value: object) -> int:
    """``value`` as an int >= 1 (a number of states or actions)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_reward(value: object) -> float:
    """``value`` as a finite float (NaN or infinite rewards would poison Q)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not math.isfinite(float(value)):
        raise ValueError(f"reward must be a finite number, got {value!r}")
    return float(value)
