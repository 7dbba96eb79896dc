"""Durable learning under SIGKILL: a learner killed at random moments, over and over, then
compared with one that never stopped (issue 6, "Durable learning").

A child process learns SSPQL on a small chain, journaling every transition; the test kills it
with SIGKILL at a random moment after it restored itself, restarts it, and repeats. At the end
the journal must hold exactly the transitions of the uninterrupted run (none lost, none twice,
in order) and the restored learner must equal the uninterrupted one: Q, model, plan, counters
and RNG state, bit for bit.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support.durable_child import SPEC, MemoryLearner, learn

from controller.durable import open_read_only
from controller.durable.journal import Journal, Kind
from controller.durable.store import JOURNAL_NAME

TESTS = Path(__file__).parent
"""Where ``python -m support.durable_child`` finds its module."""
KILLS = 20
TOTAL_STEPS = 1500
START_DEADLINE_S = 30.0


def _start(directory: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(  # noqa: S603 - our own test child
        [sys.executable, "-m", "support.durable_child", str(directory), str(TOTAL_STEPS)],
        cwd=TESTS,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _wait_ready(child: subprocess.Popen[str]) -> str:
    """The child's first line (``ready N`` or, if it finished at once, ``done``)."""
    assert child.stdout is not None
    readable, _, _ = select.select([child.stdout], [], [], START_DEADLINE_S)
    assert readable, f"child printed nothing within {START_DEADLINE_S} s"
    line = child.stdout.readline()
    assert line, f"child exited ({child.wait()}) before restoring"
    return line.strip()


def _stop(child: subprocess.Popen[str]) -> None:
    if child.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            child.kill()
    child.wait(timeout=10)
    if child.stdout is not None:
        child.stdout.close()


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing_and_counts_nothing_twice(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(6)
    directory = tmp_path / "approach"
    resumed_at: list[int] = []
    for _ in range(KILLS):
        child = _start(directory)
        try:
            first = _wait_ready(child)
            if not first.startswith("ready"):
                break  # finished before we could kill it
            resumed_at.append(int(first.split()[1]))
            time.sleep(float(rng.uniform(0.0, 0.12)))
            child.send_signal(signal.SIGKILL)
        finally:
            _stop(child)
    child = _start(directory)
    try:
        assert child.wait(timeout=60) == 0
        assert child.stdout is not None and child.stdout.read().split()[-1] == "done"
    finally:
        _stop(child)

    # The kills landed while learning: each run resumed further along.
    assert len(resumed_at) == KILLS
    assert resumed_at == sorted(resumed_at) and len(set(resumed_at)) >= 5

    reference = MemoryLearner()
    learn(reference, TOTAL_STEPS)

    with Journal(directory / JOURNAL_NAME, read_only=True) as journal:
        rows = list(journal.records())
    assert [row.seq for row in rows] == list(range(1, len(rows) + 1))
    steps = [(r.state, r.action, r.reward, r.next_state, r.terminated)
             for r in rows if r.kind is Kind.STEP]
    assert steps == reference.transitions  # none lost, none twice, same order and outcomes
    assert sum(r.kind is Kind.EPISODE_END for r in rows) == reference.agent.episodes

    restored = open_read_only(directory)
    assert restored.spec == SPEC
    mine, theirs = restored.agent.state_dict(), reference.agent.state_dict()
    assert mine.meta == theirs.meta  # counters, config, RNG state
    assert mine.arrays.keys() == theirs.arrays.keys()
    for name, array in theirs.arrays.items():
        np.testing.assert_array_equal(mine.arrays[name], array, err_msg=name)
    # ...and it goes on choosing exactly as the uninterrupted learner does.
    assert [restored.agent.act(s % 5) for s in range(50)] == [
        reference.agent.act(s % 5) for s in range(50)
    ]
