"""A one-line progress bar on stderr for long in-process runs and benchmarks (no dependency)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """``[#####.....] 12/40 label 3.1 s`` redrawn in place; ``close`` ends the line.

    Redraws at most every ``interval`` seconds so that a fast loop is not slowed by it.
    """

    def __init__(
        self, total: int, label: str = "", *, stream: TextIO | None = None, interval: float = 0.2
    ) -> None:
        if total < 0:
            raise ValueError(f"total must be >= 0, got {total}")
        self.total, self.label = total, label
        self.count = 0
        self._stream = stream or sys.stderr
        self._interval = interval
        self._start = self._drawn = time.monotonic()

    def update(self, count: int = 1, label: str | None = None) -> None:
        """Advance by ``count`` and optionally change the label."""
        self.count = min(self.count + count, self.total)
        if label is not None:
            self.label = label
        now = time.monotonic()
        if now - self._drawn >= self._interval or self.count == self.total:
            self._draw(now)

    def close(self) -> None:
        """Draw the final state and end the line."""
        self._draw(time.monotonic())
        self._stream.write("\n")
        self._stream.flush()

    def _draw(self, now: float) -> None:
        self._drawn = now
        width = 30
        filled = width * self.count // self.total if self.total else width
        bar = "#" * filled + "." * (width - filled)
        elapsed = now - self._start
        self._stream.write(f"\r[{bar}] {self.count}/{self.total} {self.label} {elapsed:.1f} s ")
        self._stream.flush()
