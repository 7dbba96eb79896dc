"""Fixtures shared by every test: free loopback ports and processes that are always ended."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from runtime.processes import free_port

__all__ = ["ROOT", "ProcessGroup", "free_port"]

ROOT = Path(__file__).resolve().parent.parent


class ProcessGroup:
    """Starts `python -m sspql.cli ...` children and guarantees they end with the test."""

    def __init__(self) -> None:
        self.children: list[subprocess.Popen[bytes]] = []

    def start(
        self, *args: str, env: dict[str, str] | None = None, **kwargs: Any
    ) -> subprocess.Popen[bytes]:
        """Start ``sspql <args>`` in its own process group (so a kill reaches grandchildren)."""
        child_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        child = subprocess.Popen(  # noqa: S603 - our own entry point
            [sys.executable, "-m", "sspql.cli", *args],
            cwd=ROOT,
            env=child_env,
            start_new_session=True,
            **kwargs,
        )
        self.children.append(child)
        return child

    def kill_all(self) -> None:
        """SIGKILL every child's process group and reap it."""
        for child in self.children:
            if child.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGKILL)
            child.wait(timeout=10)


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Children started through this fixture are killed when the test ends, pass or fail."""
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.kill_all()


@pytest.fixture
def loopback_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return free_port()
