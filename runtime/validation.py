"""Range checks for config structs (controller, drivers, simulator, learners), with errors
naming the bad field.

Called from ``__post_init__``, so they guard both direct construction (``ValueError``) and
decoding from TOML/JSON (msgspec re-raises them as ``ValidationError`` with the field path).
"""

from __future__ import annotations

import math

import msgspec


def check_range(
    name: str,
    value: float,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ``ValueError`` unless ``value`` is finite and within [low, high] (or open ends).

    ``name`` is the qualified field name, e.g. ``"WorldConfig.dt"``.
    """
    below = value <= low if low_open else value < low
    above = value >= high if high_open else value > high
    if not math.isfinite(value) or below or above:
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        raise ValueError(f"{name} must be in {left}{low}, {high}{right}, got {value!r}")


def check_positive(name: str, value: float) -> None:
    """Raise ``ValueError`` unless ``value`` is finite and > 0."""
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")


def check_fields_positive(struct: msgspec.Struct) -> None:
    """:func:`check_positive` on every field of ``struct``, each named ``Type.field``."""
    for name in struct.__struct_fields__:
        check_positive(f"{type(struct).__name__}.{name}", getattr(struct, name))
