"""Durable learning: every transition journaled before the next action, atomic snapshots,
and a restore that resumes exactly where the learner stopped (see :mod:`.store`)."""

from controller.durable.journal import JournalError
from controller.durable.store import (
    AgentSpec,
    DurableLearner,
    Progress,
    RestoreReport,
    StateError,
    learner_dirs,
    open_read_only,
)

__all__ = [
    "AgentSpec",
    "DurableLearner",
    "JournalError",
    "Progress",
    "RestoreReport",
    "StateError",
    "learner_dirs",
    "open_read_only",
]
