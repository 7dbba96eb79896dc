"""Waiting on a condition that has nothing to block on (a file, a counter) with a deadline."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from typing import Any


def wait_for(
    condition: Callable[[], object],
    timeout: float,
    what: str | Callable[[], str],
    *,
    alive: subprocess.Popen[Any] | None = None,
    interval: float = 0.05,
) -> None:
    """Poll ``condition`` every ``interval`` s until it holds; AssertionError naming ``what``
    after ``timeout`` s, or as soon as the ``alive`` process exits (with its stderr when piped).
    ``what`` may be a function, called only on failure (e.g. for the processes' logs).

    For what only polling can see (a file another process writes, a device's flag); where a
    callback can signal, wait on a condition variable instead (``support.nodes.Probe.wait``).
    """
    deadline = time.monotonic() + timeout
    describe = what if callable(what) else lambda: what
    while not condition():
        if alive is not None and alive.poll() is not None:
            stderr = alive.communicate()[1] if alive.stderr is not None else ""
            text = stderr.decode() if isinstance(stderr, bytes) else stderr
            raise AssertionError(f"{describe()}: the process exited ({alive.returncode}) {text}")
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {describe()}")
        time.sleep(interval)
