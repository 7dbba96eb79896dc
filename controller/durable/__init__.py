"""Durable learning: every transition journaled before the next action, atomic snapshots,
a restore that resumes exactly where the learner stopped (see :mod:`.store`), one writer per
directory (:mod:`.lock`) and a way back from a damaged journal (:mod:`.repair`)."""

from controller.durable.errors import StateLocked
from controller.durable.journal import JournalError
from controller.durable.lock import DirectoryLock
from controller.durable.repair import Repair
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
    "DirectoryLock",
    "DurableLearner",
    "JournalError",
    "Progress",
    "Repair",
    "RestoreReport",
    "StateError",
    "StateLocked",
    "learner_dirs",
    "open_read_only",
]
