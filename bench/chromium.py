"""Headless Chromium driven over the DevTools protocol, to take screenshots of a web page.

A plain ``chromium --headless --screenshot`` of the Rerun web viewer catches only its loading
screen: the viewer needs tens of seconds to minutes of real time before it shows the
recording. So Chromium runs with ``--remote-debugging-pipe`` (the protocol's JSON messages,
each ending in a NUL byte, on file descriptors 3 (commands in) and 4 (replies and events out):
no WebSocket library needed), opens the page and is asked for screenshots whenever the caller
wants them.

Chromium runs headless, without sandbox, GPU (the page gets the software rasterizer),
QUIC, first-run, background networking, component updates, sync or crash reports, in a fresh
profile that is deleted afterwards.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from runtime.processes import stop_child

COMMAND_FD, REPLY_FD = 3, 4
"""The child's file descriptors of ``--remote-debugging-pipe``."""

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-crash-reporter",
    "--remote-debugging-pipe",
)
"""Chromium's command-line flags (besides the profile and window size)."""

REPLY_TIMEOUT_S = 300.0
"""Longest wait for one DevTools reply: a screenshot waits for a frame, which a busy software
rasterizer on two cores can take minutes to draw."""

STOP_GRACE_S = 10.0
"""How long Chromium may take to exit after ``Browser.close`` or SIGTERM."""


class BrowserError(RuntimeError):
    """Chromium failed, went away or refused a command; the text says which."""


def find_chromium() -> str | None:
    """Path of Debian's ``chromium`` (or a ``chromium-browser``), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Chromium:
    """One headless Chromium with one page of ``width`` x ``height`` CSS pixels.

    Use as a context manager: leaving it closes the browser (SIGKILL if it lingers) and
    deletes the profile.
    """

    def __init__(self, executable: str, *, width: int = 1920, height: int = 1080) -> None:
        self._profile = tempfile.mkdtemp(prefix="sspql-chromium-")
        commands_read, self._commands = os.pipe()
        self._replies, replies_write = os.pipe()

        def plumb() -> None:
            """In the child: its pipe ends on descriptors 3 and 4, inheritable by Chromium
            (moved out of the way first, so neither end overwrites the other)."""
            commands = fcntl.fcntl(commands_read, fcntl.F_DUPFD_CLOEXEC, 10)
            replies = fcntl.fcntl(replies_write, fcntl.F_DUPFD_CLOEXEC, 10)
            os.dup2(commands, COMMAND_FD)
            os.dup2(replies, REPLY_FD)

        self.process = subprocess.Popen(  # noqa: S603 - the system's chromium, our flags
            [executable, *FLAGS, f"--user-data-dir={self._profile}",
             f"--window-size={width},{height}", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            close_fds=False,  # our other descriptors are close-on-exec; 3 and 4 must stay
            preexec_fn=plumb,  # noqa: PLW1509 - no threads here
            start_new_session=True,
        )
        os.close(commands_read)
        os.close(replies_write)
        self._next_id = 0
        self._buffer = b""
        self._session = ""
        try:
            target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
            self._session = self.call(
                "Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            self.call("Emulation.setDeviceMetricsOverride", {
                "width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> Chromium:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.close()

    def call(self, method: str, params: dict[str, Any] | None = None, *,
             timeout: float = REPLY_TIMEOUT_S) -> dict[str, Any]:
        """Send one DevTools command (to the page once attached) and return its result."""
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if self._session:
            message["sessionId"] = self._session
        try:
            os.write(self._commands, json.dumps(message).encode() + b"\0")
        except OSError as error:
            raise BrowserError(f"chromium went away ({error})") from error
        deadline = time.monotonic() + timeout
        while True:
            reply = self._read(deadline)
            if reply.get("id") != self._next_id:
                continue  # an event, or the reply to an earlier command
            if "error" in reply:
                raise BrowserError(f"{method}: {reply['error'].get('message', reply['error'])}")
            result: dict[str, Any] = reply.get("result", {})
            return result

    def _read(self, deadline: float) -> dict[str, Any]:
        """The next message Chromium sends, waiting until ``deadline`` (monotonic s)."""
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._replies], [], [], left)[0]:
                raise BrowserError("chromium did not answer in time")
            chunk = os.read(self._replies, 1 << 20)
            if not chunk:
                raise BrowserError(f"chromium exited (code {self.process.poll()})")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        parsed: dict[str, Any] = json.loads(message)
        return parsed

    def open(self, url: str) -> None:
        """Navigate the page to ``url`` (returns once the navigation started)."""
        self.call("Page.navigate", {"url": url})

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page."""
        reply = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        if "exceptionDetails" in reply:
            raise BrowserError(f"{expression}: {reply['exceptionDetails'].get('text')}")
        return reply["result"].get("value")

    def screenshot(self, *, timeout: float = REPLY_TIMEOUT_S) -> bytes:
        """A PNG of the page as it is drawn next (waiting up to ``timeout`` s for a frame)."""
        reply = self.call("Page.captureScreenshot", {"format": "png"}, timeout=timeout)
        return base64.b64decode(reply["data"])

    def close(self) -> None:
        """Close the browser, kill it if it lingers, delete its profile."""
        if self.process.poll() is None:
            with contextlib.suppress(BrowserError):
                self._session = ""
                self.call("Browser.close", timeout=STOP_GRACE_S)
            stop_child(self.process, STOP_GRACE_S, terminate=False)
        with contextlib.suppress(ProcessLookupError):  # helpers left in its group (crashpad)
            os.killpg(self.process.pid, signal.SIGKILL)
        for fd in (self._commands, self._replies):
            with contextlib.suppress(OSError):
                os.close(fd)
        shutil.rmtree(self._profile, ignore_errors=True)


def save(png: bytes, path: Path) -> Path:
    """Write a screenshot to ``path`` (its folder made if needed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path
