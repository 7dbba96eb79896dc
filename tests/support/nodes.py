"""Test-side Zenoh peers and node command lines: a probe that records and publishes, a watch
of the ground truth and the controller's state, two in-process nodes."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import zenoh

from interfaces.codec import decode
from interfaces.keys import Keys
from interfaces.messages import ControllerState, SimTruth
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.node import Node
from runtime.peer import Peer

KEYS = Keys("sim")

LEARNING_STEPS = 3
"""Learning steps a run through the real drivers must reach (with the robot moved 0.1 m)."""


class Probe(Peer):
    """The test's own Zenoh peer (:class:`runtime.peer.Peer`), connected to ``endpoints``:
    records what the nodes publish (:meth:`watch`) and publishes test input (:meth:`put`).

    Use in a ``with`` block; :meth:`wait` blocks until a predicate over the recorded samples
    holds and fails the test, with what came last, when the deadline passes.
    """

    def __init__(self, endpoints: list[str]) -> None:
        super().__init__(ZenohConfig(connect=endpoints))

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        """Block until ``predicate()`` holds; AssertionError naming ``what`` after ``timeout``."""
        if not self.until(predicate, timeout):
            recent = {key: self.copy(samples)[-3:] for key, samples in self.watched.items()}
            raise AssertionError(
                f"timed out after {timeout} s waiting for {what}; last seen: {recent}"
            )

    def snapshot(self, key: str) -> list[Any]:
        """A copy of what was recorded on ``key`` so far."""
        return self.copy(self.watched[key])


def node_args(node: str, endpoint: str, *extra: str) -> list[str]:
    """Command line of ``sspql <node>`` on ``endpoint`` (the base listens, others connect)."""
    side = "--listen" if node == "sim-base" else "--connect"
    return [node, side, endpoint, "--log-level", "INFO", *extra]


@contextmanager
def node_pair(port: int, listener: str, connector: str) -> Iterator[tuple[Node, Node]]:
    """Two nodes on 127.0.0.1:``port`` (robot "t"): ``listener`` listens, ``connector``
    connects; both nodes and sessions are closed on exit, pass or fail."""
    keys = Keys("t")
    endpoint = loopback(port)
    with (
        open_session(ZenohConfig(listen=[endpoint])) as served,
        open_session(ZenohConfig(connect=[endpoint])) as asking,
    ):
        first, second = Node(served, keys, listener), Node(asking, keys, connector)
        try:
            yield first, second
        finally:
            first.close()
            second.close()


class Watch:
    """The latest ground truth and controller state, from Zenoh's callback threads."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.first: SimTruth | None = None
        self.truth: SimTruth | None = None
        self.state: ControllerState | None = None

    def on_truth(self, sample: zenoh.Sample) -> None:
        truth = decode(sample.payload.to_bytes(), SimTruth)
        with self.lock:
            self.first = self.first or truth
            self.truth = truth

    def on_state(self, sample: zenoh.Sample) -> None:
        state = decode(sample.payload.to_bytes(), ControllerState)
        with self.lock:
            self.state = state

    def moved(self) -> float:
        with self.lock:
            if self.first is None or self.truth is None:
                return 0.0
            return math.hypot(
                self.truth.robot_x - self.first.robot_x, self.truth.robot_y - self.first.robot_y
            )

    def steps(self) -> int:
        with self.lock:
            return self.state.step if self.state is not None else 0
