"""Seeded random draws for the simulator's hot loops.

A scalar call on a ``numpy.random.Generator`` costs about a microsecond of call overhead; the
world draws a few normals per tick, so it takes them from blocks drawn in one call instead. The
sequence depends only on the seed, so runs stay reproducible.
"""

from __future__ import annotations

import numpy as np

_BLOCK = 4096
_SLICE = 64
"""Draws converted to Python floats at a time: a short run (one model sample of the paper
bench is a dozen ticks) uses a few of a block's draws, and converting them all cost more than
drawing them."""


class NormalStream:
    """Standard normal numbers served one at a time from blocks of a seeded Generator.

    A block is drawn from the generator whole, as soon as its first number is needed (so the
    generator's other users, e.g. the camera's detection draws, see the same sequence after it
    whatever is served), and converted to floats a slice at a time.
    """

    def __init__(self, seed: int | np.random.SeedSequence | None) -> None:
        self.rng = np.random.default_rng(seed)
        self._block = np.empty(0)
        self._start = 0
        self._slice: list[float] = []
        self._next = 0

    def __call__(self) -> float:
        """The next standard normal draw."""
        if self._next == len(self._slice):
            if self._start == len(self._block):
                self._block = self.rng.standard_normal(_BLOCK)
                self._start = 0
            self._slice = self._block[self._start : self._start + _SLICE].tolist()
            self._start += len(self._slice)
            self._next = 0
        value = self._slice[self._next]
        self._next += 1
        return value
