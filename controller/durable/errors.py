"""The errors of durable learning that a user meets (printed as one line, never a traceback)."""

from __future__ import annotations


class StateError(RuntimeError):
    """A learner directory that cannot be restored or written as asked; the text says what
    to do."""


class StateLocked(StateError):
    """Another live process writes to this state directory; the text names it."""
