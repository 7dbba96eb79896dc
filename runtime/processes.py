"""Child processes of the service's launchers (``sspql sim``, ``sspql view``, the benches):
a free loopback port to hand them, ending them with their parent, stopping them in order.

One place for what every launcher needs, so each child is started and stopped the same way.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import socket
import subprocess
from typing import Any

LOOPBACK = "127.0.0.1"

PR_SET_PDEATHSIG = 1
"""Linux ``prctl`` option: the signal a child gets when its parent dies."""


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((LOOPBACK, 0))
        port: int = probe.getsockname()[1]
        return port


def die_with_parent() -> None:
    """In the child before exec (``preexec_fn``): SIGTERM when the parent dies, whatever
    kills it; exit at once if it already has (it died before ``prctl`` took effect)."""
    parent = os.getppid()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:
        os._exit(1)


def stop_child(process: subprocess.Popen[Any], grace_s: float, *, terminate: bool = True) -> int:
    """SIGTERM ``process`` (unless ``terminate`` is False: it was asked to stop another way),
    wait up to ``grace_s`` seconds, then SIGKILL its process group; its exit code."""
    if process.poll() is None:
        if terminate:
            with contextlib.suppress(ProcessLookupError):
                process.terminate()
        try:
            process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:  # not a group leader (no new session): the child alone
                with contextlib.suppress(ProcessLookupError):
                    process.kill()
            process.wait()
    return process.returncode
