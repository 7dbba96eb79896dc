"""The Rerun viewer as a child of ``sspql view``: on free loopback ports, ended with its parent.

``rerun FILES --serve-web`` serves the web viewer over HTTP and the recording over gRPC. The
page opens the recording only when its address names the gRPC source in its query
(``/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3APORT%2Fproxy``; without it Rerun shows its welcome
page), so :func:`web_url` builds that link for ``sspql view`` to print. Both ports are picked
free (a fixed gRPC port made a second viewer fail), and the child dies with its parent:
SIGTERM, SIGHUP and Ctrl-C stop it before ``sspql view`` exits, quietly, and Linux's
``PR_SET_PDEATHSIG`` sends it SIGTERM if the parent is killed outright.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import FrameType
from typing import TextIO
from urllib.parse import quote

from runtime.processes import LOOPBACK, die_with_parent, free_port, stop_child

__all__ = ["LOOPBACK", "free_port"]  # LOOPBACK: where the viewer listens (an SSH tunnel else)

START_TIMEOUT_S = 30.0
"""Longest wait for a started viewer to listen on both ports."""

STOP_GRACE_S = 5.0
"""How long the viewer may take to exit after SIGTERM before it is killed."""

POLL_S = 0.05
"""How often a starting viewer's ports are tried."""

ATTEMPTS = 3
"""Starts tried with fresh ports when a viewer exits before it listens (a port picked free
can be taken by another process before the viewer binds it)."""

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
"""Signals that stop the viewer like Ctrl-C (SIGINT) does."""


class Stopped(Exception):
    """A stop signal arrived; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclass(frozen=True, slots=True)
class WebPorts:
    """The two loopback ports of a web viewer: the page (HTTP) and the recording (gRPC)."""

    web: int
    grpc: int

    @property
    def url(self) -> str:
        """The page that opens the recording (see :func:`web_url`)."""
        return web_url(self.web, self.grpc)


def source_url(grpc_port: int) -> str:
    """The gRPC address of the recording a web viewer serves on ``grpc_port``."""
    return f"rerun+http://{LOOPBACK}:{grpc_port}/proxy"


def web_url(web_port: int, grpc_port: int) -> str:
    """The address of the viewer page on ``web_port`` with the recording on ``grpc_port``."""
    return f"http://{LOOPBACK}:{web_port}/?url={quote(source_url(grpc_port), safe='')}"


def port_free(port: int) -> bool:
    """Whether ``port`` can be bound on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((LOOPBACK, port))
        except OSError:
            return False
        return True


def listening(port: int) -> bool:
    """Whether something accepts TCP connections on loopback ``port``."""
    try:
        with socket.create_connection((LOOPBACK, port), timeout=POLL_S):
            return True
    except OSError:
        return False


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Within: SIGTERM and SIGHUP raise :class:`Stopped` (as SIGINT raises KeyboardInterrupt),
    so the code holding the child can end it; the previous handlers come back after."""

    def stop(signum: int, _frame: FrameType | None) -> None:
        raise Stopped(signum)

    previous = {signum: signal.signal(signum, stop) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


class ViewerChild:
    """A viewer process in its own session (a terminal's Ctrl-C reaches only the parent,
    which stops it), sent SIGTERM by the kernel if the parent dies first."""

    def __init__(self, command: list[str]) -> None:
        # rerun's INFO log prints its own link, with localhost and without the recording
        env = {"RUST_LOG": "warn", **os.environ}
        self.process = subprocess.Popen(  # noqa: S603 - the rerun tool, our own arguments
            command,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
            preexec_fn=die_with_parent if sys.platform == "linux" else None,  # noqa: PLW1509
        )

    @property
    def pid(self) -> int:
        """The viewer's process id."""
        return self.process.pid

    def wait_listening(self, ports: WebPorts, timeout: float = START_TIMEOUT_S) -> bool:
        """Wait until both ports accept connections; False if the viewer exits first or the
        ``timeout`` (s) passes."""
        deadline = time.monotonic() + timeout
        while self.process.poll() is None and time.monotonic() < deadline:
            if listening(ports.web) and listening(ports.grpc):
                return True
            time.sleep(POLL_S)
        return False

    def wait(self) -> int:
        """Wait until the viewer exits; its exit code."""
        return self.process.wait()

    def stop(self) -> int:
        """SIGTERM, wait up to :data:`STOP_GRACE_S`, then SIGKILL; the exit code."""
        return stop_child(self.process, STOP_GRACE_S)


def exit_code(interrupt: BaseException) -> int:
    """The shell's exit code for a stop by signal: 128 + its number (130 for Ctrl-C)."""
    signum = interrupt.signum if isinstance(interrupt, Stopped) else signal.SIGINT
    return 128 + int(signum)


def supervise(command: list[str]) -> int:
    """Run a viewer until it exits, or until Ctrl-C, SIGTERM or SIGHUP stop it (quietly);
    the viewer's exit code, or 128 + the signal's number."""
    with stop_signals():
        child = None
        try:
            child = ViewerChild(command)
            return child.wait()
        except (KeyboardInterrupt, Stopped) as interrupt:
            return exit_code(interrupt)
        finally:
            if child is not None:
                child.stop()


def serve_web(
    command: Callable[[WebPorts], list[str]],
    web_port: int = 0,
    *,
    describe: Callable[[WebPorts], str] = lambda ports: f"open {ports.url}",
    out: TextIO | None = None,
) -> int:
    """Serve a web viewer (``command(ports)`` starts it) on ``web_port`` (0: a free one) and
    a free gRPC port until it exits or is stopped; prints ``describe(ports)`` once it listens.

    Returns the viewer's exit code, 128 + a stop signal's number, or 1 with a one-line error
    on stderr when the port is taken or the viewer never listens.
    """
    stream = out or sys.stdout
    if web_port and not port_free(web_port):
        print(f"sspql view: port {web_port} is in use: name another with --web PORT, or give "
              "--web alone to pick a free one", file=sys.stderr)
        return 1
    with stop_signals():
        child = None
        try:
            for _ in range(ATTEMPTS):
                ports = WebPorts(web_port or free_port(), free_port())
                child = ViewerChild(command(ports))
                if child.wait_listening(ports):
                    print(describe(ports), file=stream, flush=True)
                    return child.wait()
                if child.process.poll() is None:  # alive but deaf: no point retrying
                    break
            print(f"sspql view: the Rerun web viewer did not start (last tried ports "
                  f"{ports.web} and {ports.grpc}; its messages are above)", file=sys.stderr)
            return 1
        except (KeyboardInterrupt, Stopped) as interrupt:
            return exit_code(interrupt)
        finally:
            if child is not None:
                child.stop()
