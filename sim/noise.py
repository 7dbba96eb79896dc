"""Seeded random draws for the simulator's hot loops.

A scalar call on a ``numpy.random.Generator`` costs about a microsecond of call overhead; the
world draws a few normals per tick, so it takes them from blocks drawn in one call instead. The
sequence depends only on the seed, so runs stay reproducible.
"""

from __future__ import annotations

import numpy as np

_BLOCK = 4096


class NormalStream:
    """Standard normal numbers served one at a time from blocks of a seeded Generator."""

    def __init__(self, seed: int | np.random.SeedSequence | None) -> None:
        self.rng = np.random.default_rng(seed)
        self._block: list[float] = []
        self._next = 0

    def __call__(self) -> float:
        """The next standard normal draw."""
        if self._next == len(self._block):
            self._block = self.rng.standard_normal(_BLOCK).tolist()
            self._next = 0
        value = self._block[self._next]
        self._next += 1
        return value
