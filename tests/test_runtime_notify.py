"""systemd's notify protocol against a fake ``NOTIFY_SOCKET`` (a unix datagram socket here)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from support.nodes import KEYS, Probe

from interfaces.codec import decode, encode
from interfaces.messages import EpisodeRequest, EpisodeStart, SimClock
from interfaces.session import ZenohConfig, loopback
from runtime.node import NodeHooks
from runtime.notify import Notifier
from sim.base_node import SimBaseConfig, run_sim_base


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    """A datagram socket standing in for systemd's: (its NOTIFY_SOCKET value, the socket)."""
    path = tmp_path / "notify"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(5.0)
    try:
        yield str(path), server
    finally:
        server.close()


def _receive(server: socket.socket) -> str:
    return server.recv(4096).decode()


@contextmanager
def filled(path: str) -> Iterator[int]:
    """The supervisor's queue at ``path`` filled (``net.unix.max_dgram_qlen`` datagrams, 10
    by default) by a sender of the test's own, as when systemd falls behind or a test stops
    reading: yields how many datagrams it queued."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_NONBLOCK) as sender:
        queued = 0
        while True:
            try:
                sender.sendto(b"FILLER=1", path)
            except BlockingIOError:
                break
            queued += 1
        yield queued


def _drain(server: socket.socket, count: int) -> None:
    """Read ``count`` filler datagrams off ``server``."""
    assert [_receive(server) for _ in range(count)] == ["FILLER=1"] * count


def _returns(calls: Callable[[], None], timeout: float = 5.0) -> bool:
    """Whether ``calls()`` returns within ``timeout`` s (it runs on a daemon thread, which a
    blocked ``sendto`` leaves when the test closes the socket)."""
    worker = threading.Thread(target=calls, daemon=True)
    worker.start()
    worker.join(timeout)
    return not worker.is_alive()


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_without_notify_socket_every_call_is_a_no_op() -> None:
    notifier = Notifier.from_environment({"WATCHDOG_USEC": "1000000"})
    assert not notifier.enabled and notifier.watchdog_interval is None
    notifier.ready("up")
    notifier.status("working")
    notifier.kick()
    notifier.stopping()


def test_ready_status_stopping_messages(notify_socket: tuple[str, socket.socket]) -> None:
    path, server = notify_socket
    with Notifier.from_environment({"NOTIFY_SOCKET": path}) as notifier:
        notifier.ready("controller: restored 12 episodes")
        assert _receive(server) == "READY=1\nSTATUS=controller: restored 12 episodes"
        notifier.status("episode 13\nstep 4")
        assert _receive(server) == "STATUS=episode 13 step 4"
        notifier.stopping()
        assert _receive(server) == "STOPPING=1"


def test_watchdog_cadence_is_half_of_watchdog_usec(
    notify_socket: tuple[str, socket.socket],
) -> None:
    path, server = notify_socket
    clock = FakeClock()
    with Notifier(path, 2_000_000, clock=clock) as notifier:  # WatchdogSec=2s
        assert notifier.watchdog_interval == 1.0
        notifier.ready()
        _receive(server)
        server.setblocking(False)
        sent = []
        for _ in range(32):  # an 8 Hz loop kicking every tick for 4 s
            clock.now += 0.125
            notifier.kick()
            try:
                sent.append(_receive(server))
            except BlockingIOError:
                sent.append("")
        assert sent == ([""] * 7 + ["WATCHDOG=1"]) * 4  # once per second, not once per tick


def test_a_full_notify_socket_defers_messages_instead_of_blocking(
    notify_socket: tuple[str, socket.socket], caplog: pytest.LogCaptureFixture,
) -> None:
    """A supervisor that does not read must not stall the loop that notifies it (a blocking
    sendto hung the simulated base): every call returns at once, and what could not be sent
    goes out, in order, once the queue has room again."""
    path, server = notify_socket
    clock = FakeClock()
    with Notifier(path, 2_000_000, clock=clock) as notifier:
        with filled(path) as queued:

            def calls() -> None:
                notifier.ready("up")
                for _ in range(3):  # three pings due, none can go
                    clock.now += 1.0
                    notifier.kick()
                notifier.status("episode 1")

            assert _returns(calls), "a notifier call blocked on the full socket"
            _drain(server, queued)
            server.setblocking(False)
            with pytest.raises(BlockingIOError):
                _receive(server)  # nothing of the notifier's slipped in
            server.setblocking(True)
            notifier.kick()
            notifier.status("episode 1")
            assert [_receive(server) for _ in range(3)] == [
                "READY=1\nSTATUS=up", "WATCHDOG=1", "STATUS=episode 1"]  # READY first
        with filled(path) as queued:
            assert _returns(notifier.stopping)
    assert "notify socket is full" in caplog.text
    assert "['STOPPING=1'] not sent: the notify socket stayed full" in caplog.text


def test_watchdog_for_another_pid_is_ignored_and_bad_values_refused() -> None:
    env = {"NOTIFY_SOCKET": "@sspql-test", "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}
    assert Notifier.from_environment(env).watchdog_interval is None
    env["WATCHDOG_PID"] = str(os.getpid())
    assert Notifier.from_environment(env).watchdog_interval == 0.25
    with pytest.raises(ValueError, match="WATCHDOG_USEC must be an integer"):
        Notifier.from_environment({"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "soon"})
    with pytest.raises(ValueError, match="absolute path or start with '@'"):
        Notifier("relative/socket")


def test_abstract_namespace_socket() -> None:
    name = f"sspql-notify-test-{os.getpid()}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(b"\0" + name.encode())
    server.settimeout(5.0)
    try:
        with Notifier.from_environment({"NOTIFY_SOCKET": "@" + name}) as notifier:
            notifier.ready()
        assert _receive(server) == "READY=1"
    finally:
        server.close()


# A service main the way a node writes it: activate, READY, loop kicking the watchdog,
# STOPPING when SIGTERM arrives (through the nodes' own Shutdown flag). Its READY status
# says the watchdog interval it took from WATCHDOG_USEC; its STOPPING status how often its
# loop kicked.
SERVICE = textwrap.dedent(
    """
    import time
    from runtime.node import Shutdown
    from runtime.notify import Notifier

    notifier = Notifier.from_environment()
    shutdown = Shutdown()
    kicks = 0
    with shutdown.handling_signals():
        time.sleep(0.2)                       # activation
        notifier.ready(f"up, watchdog every {notifier.watchdog_interval} s")
        while not shutdown.requested:
            time.sleep(0.01)                  # one control tick
            notifier.kick()
            kicks += 1
        notifier.stopping(f"SIGTERM after {kicks} kicks")
    """
)


def test_a_service_process_ready_watchdog_and_stopping_on_sigterm(
    notify_socket: tuple[str, socket.socket],
) -> None:
    # Each message is awaited on the socket (its 5 s timeout the deadline); the cadence in
    # time is test_watchdog_cadence_is_half_of_watchdog_usec's, on a clock of its own.
    path, server = notify_socket
    started = time.monotonic()
    child = subprocess.Popen(  # noqa: S603 - our own code
        [sys.executable, "-c", SERVICE],
        env={**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"},
    )
    try:
        assert _receive(server) == "READY=1\nSTATUS=up, watchdog every 0.1 s"
        assert time.monotonic() - started >= 0.2  # not before activation
        for _ in range(6):
            assert _receive(server) == "WATCHDOG=1"
        child.send_signal(signal.SIGTERM)
        watchdogs, message = 6, _receive(server)
        while message == "WATCHDOG=1":
            watchdogs, message = watchdogs + 1, _receive(server)
        stopping, _, kicks = message.rpartition(" after ")
        assert stopping == "STOPPING=1\nSTATUS=SIGTERM" and kicks.endswith(" kicks")
        assert watchdogs <= int(kicks.split()[0])  # a message only when the loop kicks
        assert child.wait(timeout=10) == 0
    finally:
        if child.poll() is None:
            child.kill()
        child.wait(timeout=10)


class SteppingClock:
    """A clock that advances ``step`` seconds at each reading: the notifier then sees time
    pass by the loop's iterations, whatever the machine's load."""

    def __init__(self, step: float) -> None:
        self.step = step
        self.readings = 0

    def __call__(self) -> float:
        self.readings += 1
        return self.readings * self.step


def test_a_real_node_loop_drives_ready_and_the_watchdog(
    notify_socket: tuple[str, socket.socket], loopback_port: int
) -> None:
    """The simulated base node's loop through NodeHooks: READY once it serves, then a
    WATCHDOG every half interval of the notifier's clock, read once per kick of the loop."""
    path, server = notify_socket
    clock = SteppingClock(0.05)
    notifier = Notifier(path, 400_000, clock=clock)  # a WATCHDOG every 0.2 s: 4 kicks
    hooks = NodeHooks(ready=notifier.ready, watchdog=notifier.kick)
    stop = threading.Event()
    node = threading.Thread(target=run_sim_base, args=(
        SimBaseConfig(mode="realtime"), ZenohConfig(listen=[loopback(loopback_port)])),
        kwargs={"hooks": hooks, "stop": stop})
    node.start()
    try:
        assert _receive(server) == "READY=1"
        for _ in range(4):
            assert _receive(server) == "WATCHDOG=1"
        assert clock.readings >= 1 + 4 * 4  # READY's reading, then 4 kicks per WATCHDOG
    finally:
        stop.set()
        node.join(timeout=10)
        notifier.close()
    assert not node.is_alive()


def test_a_node_loop_serves_while_its_supervisor_reads_nothing(
    notify_socket: tuple[str, socket.socket], loopback_port: int
) -> None:
    """The simulated base under a supervisor whose queue is full from the start: its loop
    runs (ticks published) and answers ``sim/reset``, and READY reaches the supervisor once it
    reads again. With a blocking ``sendto`` the loop hung at READY, and a base whose notify
    socket filled while running stopped answering resets the same way."""
    path, server = notify_socket
    notifier = Notifier(path, 400_000)
    hooks = NodeHooks(ready=notifier.ready, watchdog=notifier.kick, status=notifier.status)
    endpoint = loopback(loopback_port)
    stop = threading.Event()
    with filled(path) as queued:
        node = threading.Thread(target=run_sim_base, args=(
            SimBaseConfig(), ZenohConfig(listen=[endpoint])),
            kwargs={"hooks": hooks, "stop": stop}, daemon=True)
        node.start()
        try:
            with Probe([endpoint]) as probe:
                clocks = probe.watch(KEYS.sim_clock, SimClock)
                probe.wait(lambda: bool(clocks), 20.0, "the base's first tick")
                request = EpisodeRequest(episode=1, reason="start")
                replies = list(probe.session.get(KEYS.sim_reset, payload=encode(request),
                                                 timeout=5.0))
                assert len(replies) == 1 and replies[0].ok is not None, replies
                started = decode(replies[0].ok.payload.to_bytes(), EpisodeStart)
                assert (started.episode, started.tick) == (1, 1)
            _drain(server, queued)
            assert _receive(server).startswith("READY=1")  # deferred, not lost
        finally:
            stop.set()
            server.close()  # wakes a sendto that blocked, should one have
            node.join(timeout=10)
            notifier.close()
    assert not node.is_alive()
