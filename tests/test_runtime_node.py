"""The node plumbing (runtime.node) in one process: freshness, drops, shutdown, the inbox,
queries and signals; and the nodes' configs refusing bad values."""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator

import msgspec
import pytest
import zenoh
from support.nodes import node_pair
from support.waiting import wait_for

from controller.config import ControllerConfig, Wiring
from interfaces.codec import encode
from interfaces.messages import (
    CmdVel,
    EpisodeRequest,
    EpisodeStart,
    Message,
    Odometry,
    SonarGeometry,
)
from runtime.node import DropLog, Freshness, Node, Presence, Received, Request, Shutdown
from sim.base_node import SimBaseConfig
from sim.scene import SceneConfig


def test_node_configs_refuse_bad_values_by_name() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'z'"):
        SimBaseConfig(scene=SceneConfig(scenarios=("a", "z")))
    with pytest.raises(ValueError, match="stale_s"):
        ControllerConfig(stale_s=0.0)
    with pytest.raises(ValueError, match="lockstep needs a simulator"):
        Wiring(sim=False)
    with pytest.raises(msgspec.ValidationError, match="unknown field `bogus`"):
        msgspec.json.decode(b'{"bogus": 1}', type=SimBaseConfig)


def test_freshness_reports_never_seen_and_old_keys() -> None:
    fresh = Freshness({"odom": 0.5, "sonar": 0.5})
    assert fresh.stale(0.0) == ["odom", "sonar"]
    fresh.seen("odom", 1.0)
    fresh.seen("other", 1.0)  # not watched: ignored
    assert fresh.stale(1.2) == ["sonar"]
    fresh.seen("sonar", 1.2)
    assert fresh.stale(1.4) == []
    assert fresh.stale(1.6) == ["odom"]
    with pytest.raises(ValueError, match="'odom'"):
        Freshness({"odom": 0.0})


def test_drop_log_counts_every_drop_but_logs_at_most_once_per_interval(
    caplog: pytest.LogCaptureFixture,
) -> None:
    drops = DropLog(logging.getLogger("test.drops"), interval_s=60.0)
    with caplog.at_level(logging.WARNING, logger="test.drops"):
        for _ in range(100):
            drops.record("k/a", "bad")
        drops.record("k/b", "worse")
    assert drops.snapshot() == {"k/a": 100, "k/b": 1}
    assert drops.total == 101
    assert [r.getMessage().split(" on ")[1].split(" ")[0] for r in caplog.records] == [
        "k/a",
        "k/b",
    ]


def test_shutdown_signal_handler_only_sets_the_flag() -> None:
    shutdown = Shutdown()
    with shutdown.handling_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        # the handler runs between bytecodes of this thread: wait for the flag, bounded
        assert shutdown.event.wait(5.0)
    assert shutdown.signal == signal.SIGTERM


@pytest.fixture
def two_nodes(loopback_port: int) -> Iterator[tuple[Node, Node]]:
    """A listening node "alpha" and a connected node "beta", both closed at the end."""
    with node_pair(loopback_port, "alpha", "beta") as pair:
        yield pair


def _events(node: Node, count: int, timeout: float = 5.0) -> list[object]:
    """The next ``count`` events of ``node`` (AssertionError if they do not come in time)."""
    events: list[object] = []
    deadline = time.monotonic() + timeout
    while len(events) < count and time.monotonic() < deadline:
        event = node.next_event(0.1)
        if event is not None:
            events.append(event)
    assert len(events) == count, f"got {events}"
    return events


def test_node_drops_and_counts_malformed_samples_and_delivers_valid_ones(
    two_nodes: tuple[Node, Node],
) -> None:
    alpha, beta = two_nodes
    keys = alpha.keys
    alpha.subscribe(keys.cmd_vel, CmdVel)
    alpha.watch_liveliness()
    assert _events(alpha, 1) == [Presence("beta", True)]
    _routed_and_quiet(alpha, beta, keys.cmd_vel)
    odom = Odometry(x=0.0, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=0.0)
    nan = msgspec.msgpack.encode({"type": "CmdVel", "linear": math.nan, "angular": 0.0})
    valid = encode(CmdVel(linear=0.2, angular=0.0, tick=7))
    for payload in (b"\x00garbage", encode(odom), nan, b"\x93" * 100_000, valid):
        _put(beta, keys.cmd_vel, payload)
    (event,) = _events(alpha, 1)
    assert event == Received(keys.cmd_vel, CmdVel(linear=0.2, angular=0.0, tick=7))
    assert alpha.drops.snapshot() == {keys.cmd_vel: 4}
    assert alpha.next_event(0.2) is None  # nothing else: the four were dropped, not delayed


def test_node_queries_are_validated_and_answered_through_the_loop(
    two_nodes: tuple[Node, Node],
) -> None:
    alpha, beta = two_nodes
    keys = alpha.keys
    geometry = SonarGeometry(angles=[0.0, 1.0], beam_width=0.2, min_range=0.1, max_range=5.0)
    alpha.serve(keys.sim_reset, EpisodeRequest)
    alpha.serve_constant(keys.sonar_geometry, geometry)
    # A fresh queryable is routed after a moment (a query before finds none and gets no
    # reply): ask for the constant, declared last, until it answers, each time waiting out the
    # query's timeout; sim_reset, declared before it on the same session, is routed by then.
    deadline = time.monotonic() + 20.0
    answered = None
    while not isinstance(answered, Received):
        assert time.monotonic() < deadline, "the queryables were never routed"
        beta.ask(keys.sonar_geometry, EpisodeRequest(episode=0, reason=""), SonarGeometry, 1.0)
        answered = beta.next_event(1.5)
    assert answered.message == geometry
    beta.session.get(keys.sim_reset, payload=b"junk", timeout=2.0)  # refused, counted
    beta.ask(keys.sim_reset, EpisodeRequest(episode=3, reason="start"), EpisodeStart, 2.0)
    (request,) = _events(alpha, 1)
    assert isinstance(request, Request) and request.message.episode == 3
    deadline = time.monotonic() + 5.0  # the junk query may come after the valid one
    while not alpha.drops.total and time.monotonic() < deadline:
        assert alpha.next_event(0.05) is None
    request.reply(EpisodeStart(episode=3, scenario="a", tick=9, previous_box_in_goal=False))
    (reply,) = _events(beta, 1)
    assert isinstance(reply, Received) and isinstance(reply.message, EpisodeStart)
    assert alpha.drops.snapshot() == {keys.sim_reset: 1}




def _until_routed(node: Node, send: Callable[[], None], keys: set[str]) -> None:
    """Send until ``node`` received a sample on each of ``keys`` (a fresh subscription is
    routed after a moment; what is published before is lost), then drain its inbox."""
    seen: set[str] = set()
    deadline = time.monotonic() + 5.0
    while seen != keys:
        assert time.monotonic() < deadline, f"only {seen} routed"
        send()
        event = node.next_event(0.05)
        while event is not None:
            if isinstance(event, Received):
                seen.add(event.key)
            event = node.next_event(0.05)


def test_publish_together_delivers_every_sample(two_nodes: tuple[Node, Node]) -> None:
    alpha, beta = two_nodes
    keys = alpha.keys
    alpha.subscribe(keys.odom, Odometry)
    alpha.subscribe(keys.cmd_vel, CmdVel)
    odom = Odometry(x=1.0, y=0.0, theta=0.0, linear=0.0, angular=0.0, stamp=0.1, tick=1)
    command = CmdVel(linear=0.1, angular=0.0, tick=1)
    samples: list[tuple[str, Message]] = [(keys.odom, odom), (keys.cmd_vel, command)]
    _until_routed(alpha, lambda: beta.publish_together(samples), {keys.odom, keys.cmd_vel})
    beta.publish_together(samples)
    received = _events(alpha, 2)
    assert Received(keys.odom, odom) in received
    assert Received(keys.cmd_vel, command) in received
    assert alpha.next_event(0.2) is None


def test_a_full_inbox_counts_what_it_drops_and_keeps_the_rest(
    two_nodes: tuple[Node, Node],
) -> None:
    alpha, beta = two_nodes
    keys = alpha.keys
    slow = Node(alpha.session, keys, "slow", inbox_size=2)  # a loop that fell behind
    try:
        slow.subscribe(keys.cmd_vel, CmdVel)
        _routed_and_quiet(slow, beta, keys.cmd_vel)
        for tick in range(1, 6):
            _put(beta, keys.cmd_vel, encode(CmdVel(linear=0.0, angular=0.0, tick=tick)))
        wait_for(lambda: slow.drops.total >= 3, 5.0, "three drops", interval=0.01)
        assert slow.drops.snapshot() == {keys.cmd_vel: 3}
        kept = _events(slow, 2)
        assert [e.message.tick for e in kept if isinstance(e, Received)] == [1, 2]
        assert slow.next_event(0.1) is None
    finally:
        slow.close()


MARKER = 1000
"""Tick of the sample that marks the end of the routing samples."""


def _put(sender: Node, key: str, payload: bytes) -> None:
    """Publish ``payload`` on ``key``, blocking rather than letting Zenoh drop it: with the
    default congestion control, a quick burst on a loaded machine lost samples before they
    left (in about 1 run in 7 here), which a test counting samples cannot tell from a bug."""
    sender.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def _routed_and_quiet(node: Node, sender: Node, key: str) -> None:
    """Return once samples ``sender`` publishes on ``key`` reach ``node`` (a fresh
    subscription is routed after a moment: what is published before is lost) and none of the
    samples sent to find that out is still on its way: a marker sent after them, on the same
    key and so arriving after them, has been taken out of ``node``'s inbox."""
    command = CmdVel(linear=0.0, angular=0.0)
    _until_routed(node, lambda: _put(sender, key, encode(command)), {key})
    _put(sender, key, encode(msgspec.structs.replace(command, tick=MARKER)))
    deadline = time.monotonic() + 5.0
    while True:
        event = node.next_event(0.1)
        if isinstance(event, Received) and getattr(event.message, "tick", None) == MARKER:
            return
        assert time.monotonic() < deadline, "the marker did not come"


def test_a_signal_wakes_a_node_waiting_for_events_at_once(two_nodes: tuple[Node, Node]) -> None:
    # A stop must not wait for the loop's poll timeout, and must never depend on one: an
    # interrupted SimpleQueue.get can lose its timeout (see runtime.node).
    alpha, _ = two_nodes
    with alpha.shutdown.handling_signals():
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        started = time.monotonic()
        try:
            assert alpha.next_event(20.0) is None
        finally:
            timer.join()
        assert time.monotonic() - started < 10.0
    assert alpha.stopping and alpha.shutdown.signal == signal.SIGTERM


def test_a_signal_landing_in_a_short_wait_never_leaves_it_waiting(
    two_nodes: tuple[Node, Node],
) -> None:
    # The CPython 3.11 trap behind the wake-up item: SIGTERM lands while the loop waits for
    # a millisecond, the handler runs past that deadline, and SimpleQueue.get then waits with
    # no timeout until an item comes. Signals here come every 3 ms for a second; a stuck wait
    # would be freed only by the watchdog's item after 2 s.
    alpha, _ = two_nodes
    done, freed = threading.Event(), threading.Event()

    def signals() -> None:
        while not done.wait(0.003):
            os.kill(os.getpid(), signal.SIGTERM)

    def watchdog() -> None:
        if not done.wait(2.0):
            freed.set()
            alpha._inbox.put_nowait((-1, "", None))  # an item of no kind: next_event fails

    threads = [threading.Thread(target=signals), threading.Thread(target=watchdog)]
    longest, calls = 0.0, 0
    with alpha.shutdown.handling_signals():
        for thread in threads:
            thread.start()
        try:
            until = time.monotonic() + 1.0
            while time.monotonic() < until:
                started = time.monotonic()
                try:
                    alpha.next_event(0.001)
                except AssertionError:
                    if freed.is_set():
                        pytest.fail("a wait a signal interrupted stayed stuck until freed")
                    raise
                longest, calls = max(longest, time.monotonic() - started), calls + 1
        finally:
            done.set()
            for thread in threads:
                thread.join()
    assert calls > 50
    assert longest < 0.5
