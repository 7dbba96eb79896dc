"""systemd's notify protocol (``sd_notify``) without libsystemd: readiness, watchdog, status.

A unit with ``Type=notify`` is "started" only when the service sends ``READY=1``, so a node
calls :meth:`Notifier.ready` once its activation succeeded (drivers opened, session up, state
restored), never before. With ``WatchdogSec=`` systemd sets ``WATCHDOG_USEC`` and kills and
restarts a service that stays silent longer than that: the node's *control loop* calls
:meth:`Notifier.kick` every iteration, which sends ``WATCHDOG=1`` at most every half interval
(the cadence ``sd_watchdog_enabled(3)`` recommends), so a hung loop stops the pings and is
restarted, while a healthy one costs one clock read per tick. ``STATUS=`` lines show in
``systemctl status``; ``STOPPING=1`` is sent when the node begins its shutdown (on SIGTERM).

Sending never blocks the loop. The notify socket is a unix datagram socket whose receive
queue holds only ``net.unix.max_dgram_qlen`` (10 by default) messages: a blocking ``sendto``
to a supervisor that falls behind (or a test that stops reading) waits until it reads, and a
node's loop blocked there stops answering everything (a simulated base's ``sim/reset``
queries timed out that way). So the socket is non-blocking and a message that finds the
queue full is deferred, not lost: ``WATCHDOG=1`` is retried at the next kick, a status line
at the next status, ``READY=1`` and ``STOPPING=1`` before whatever is sent next. A supervisor
that never reads again then sees no ping and restarts the node, as it should.

Outside systemd (``NOTIFY_SOCKET`` unset) every method is a no-op, so nodes call them
unconditionally. Socket addresses starting with ``@`` are Linux abstract-namespace sockets.

Typical use in a node's ``main``::

    notifier = Notifier.from_environment()
    ...activate...
    notifier.ready("controller: learning, episode 12")
    while not stop.is_set():          # SIGTERM handler sets ``stop``
        ...one control tick...
        notifier.kick()
    notifier.stopping()
    ...deactivate, close...

or, with the nodes' loop of :mod:`runtime.node`:
``NodeHooks(ready=notifier.ready, watchdog=notifier.kick)``, then ``notifier.stopping()`` once
the loop returns.
"""

from __future__ import annotations

import collections
import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

Clock = Callable[[], float]
"""A monotonic clock in seconds."""

log = logging.getLogger(__name__)


class Notifier:
    """Sends notify messages to the socket systemd gave this service (or nothing outside it)."""

    def __init__(
        self,
        socket_path: str | None,
        watchdog_usec: int | None = None,
        *,
        clock: Clock = time.monotonic,
    ) -> None:
        """``socket_path`` is ``NOTIFY_SOCKET`` (None: disabled); ``watchdog_usec`` is the
        watchdog timeout in microseconds (None or 0: no watchdog)."""
        if watchdog_usec is not None and watchdog_usec < 0:
            raise ValueError(f"watchdog_usec must be >= 0, got {watchdog_usec}")
        self._address = _socket_address(socket_path) if socket_path else None
        self._socket: socket.socket | None = None
        self.watchdog_interval: float | None = (
            watchdog_usec / 2e6 if watchdog_usec and self._address is not None else None
        )
        """Seconds between two ``WATCHDOG=1`` (half the timeout), None when there is no
        watchdog."""
        self._clock = clock
        self._last_kick: float | None = None
        self._last_status: str | None = None
        self._pending: collections.deque[tuple[str, str | None]] = collections.deque()
        """One-off messages (``READY=1``, ``STOPPING=1``, with their status) that found the
        supervisor's queue full, oldest first: sent before anything else."""
        self._deferred = 0
        """Sends deferred since the last one that went out (for the log)."""

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """A notifier configured the way systemd starts the service.

        ``WATCHDOG_USEC`` applies only when ``WATCHDOG_PID`` is unset or is this process (a
        child of the service must not ping on its behalf).
        """
        env = os.environ if environ is None else environ
        watchdog_usec: int | None = None
        pid = env.get("WATCHDOG_PID")
        if env.get("WATCHDOG_USEC") and (not pid or pid == str(os.getpid())):
            try:
                watchdog_usec = int(env["WATCHDOG_USEC"])
            except ValueError as error:
                raise ValueError(
                    f"WATCHDOG_USEC must be an integer, got {env['WATCHDOG_USEC']!r}"
                ) from error
        return cls(env.get("NOTIFY_SOCKET") or None, watchdog_usec)

    @property
    def enabled(self) -> bool:
        """True when running under systemd with a notify socket."""
        return self._address is not None

    def ready(self, status: str | None = None) -> None:
        """Activation succeeded: systemd considers the unit started from now on."""
        self._once("READY=1", status)
        self._last_kick = self._clock()

    def status(self, text: str) -> None:
        """A one-line human status shown by ``systemctl status``; a text equal to the last
        one sent is not sent again (nodes call this with their state line every second)."""
        if text != self._last_status and self._flush():
            self._send(None, text)

    def kick(self) -> None:
        """Call once per control-loop iteration: sends ``WATCHDOG=1`` when half the watchdog
        interval has passed since the last one (the loop must iterate faster than that).
        Fits :class:`runtime.node.NodeHooks` as its ``watchdog``."""
        if not self._flush() or self.watchdog_interval is None:
            return
        now = self._clock()
        if self._last_kick is not None and now - self._last_kick < self.watchdog_interval:
            return
        if self._send("WATCHDOG=1", None):
            self._last_kick = now

    def stopping(self, status: str | None = None) -> None:
        """Shutdown has begun (sent from the SIGTERM path, before deactivating)."""
        self._once("STOPPING=1", status)

    def close(self) -> None:
        """Release the socket (further messages reopen it); say what could not be sent."""
        if self._pending:
            log.warning("sd_notify %s not sent: the notify socket stayed full",
                        [assignment for assignment, _ in self._pending])
            self._pending.clear()
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _once(self, assignment: str, status: str | None) -> None:
        """Send a one-off message after those still pending, or keep it pending."""
        if self._address is None:
            return
        self._pending.append((assignment, status))
        self._flush()

    def _flush(self) -> bool:
        """Send the pending one-off messages in order; True when none is left."""
        while self._pending:
            if not self._send(*self._pending[0]):
                return False
            self._pending.popleft()
        return True

    def _send(self, assignment: str | None, status: str | None) -> bool:
        """Send one message without blocking; False when the supervisor's queue is full (the
        caller retries later), True when it went out or failed for good (logged)."""
        if self._address is None:
            return True
        lines = [assignment] if assignment else []
        if status is not None:
            lines.append("STATUS=" + status.replace("\n", " "))
        if self._socket is None:
            self._socket = socket.socket(
                socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
            )
        try:
            self._socket.sendto("\n".join(lines).encode(), self._address)
        except BlockingIOError:
            if not self._deferred:
                log.warning("sd_notify %r deferred: the notify socket is full (the supervisor "
                            "is not reading it)", lines)
            self._deferred += 1
            return False
        except OSError as error:
            # A lost notification must not crash the node; a silent watchdog restarts it.
            log.warning("sd_notify %r failed: %s", lines, error)
            return True
        if self._deferred:
            log.info("sd_notify: the notify socket takes messages again (after %d deferred sends)",
                     self._deferred)
            self._deferred = 0
        if status is not None:
            self._last_status = status
        return True


def reporting(
    describe: Callable[[], str], status: Callable[[str], None] | None
) -> Callable[[], str]:
    """``describe`` (a node's state line for its NodeStatus) that also hands each line it
    makes to ``status`` (e.g. :meth:`Notifier.status`), so ``systemctl status`` says what the
    node says on Zenoh."""
    if status is None:
        return describe

    def described() -> str:
        line = describe()
        status(line)
        return line

    return described


def _socket_address(path: str) -> str | bytes:
    """``NOTIFY_SOCKET`` as a ``sendto`` address: ``@name`` is the abstract socket ``\\0name``."""
    if path.startswith("@"):
        return b"\0" + path[1:].encode()
    if not path.startswith("/"):
        raise ValueError(f"NOTIFY_SOCKET must be an absolute path or start with '@', got {path!r}")
    return path
