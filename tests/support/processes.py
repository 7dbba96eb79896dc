"""Child processes of the tests: ``sspql`` commands in their own process groups, always
ended with the test."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
"""The checkout: tests run commands and read config files from it."""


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
