"""A process's own Zenoh peer that watches the nodes from outside, as a test or a benchmark does.

:class:`Peer` decodes every valid sample of the keys it watches into lists it keeps, stamped
with their arrival time (monotonic s), and :meth:`Peer.wait` blocks on a condition variable
that each sample notifies until a predicate over those lists holds or a deadline passes (never
a bare sleep). It publishes too (raw bytes, garbage included). Open it on loopback
(:func:`interfaces.session.loopback`) in a ``with`` block.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from interfaces.codec import MessageError, decode
from interfaces.messages import Message
from interfaces.session import ZenohConfig, open_session

M = TypeVar("M", bound=Message)
T = TypeVar("T")

Arrivals = list[tuple[float, M]]
"""Messages of one key with their arrival times (monotonic s), oldest first."""


class Peer:
    """A Zenoh peer of its own, with the session of ``config``: what it watches, and waiting
    on it with a deadline."""

    def __init__(self, config: ZenohConfig) -> None:
        self.session = open_session(config)
        self.watched: dict[str, list[Any]] = {}
        """Key -> the live list it is kept in (for a failure message: what came last)."""
        self._changed = threading.Condition()

    def __enter__(self) -> Peer:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.session.close()

    def watch(self, key: str, kind: type[M]) -> list[M]:
        """The live list of every valid ``kind`` on ``key`` (invalid samples are dropped);
        read it in :meth:`until` predicates or through :meth:`copy`."""
        messages: list[M] = []
        self._subscribe(key, kind, messages, messages.append)
        return messages

    def arrivals(self, key: str, kind: type[M]) -> Arrivals[M]:
        """As :meth:`watch`, each message with its arrival time (monotonic s)."""
        samples: Arrivals[M] = []
        self._subscribe(key, kind, samples, lambda m: samples.append((time.monotonic(), m)))
        return samples

    def _subscribe(self, key: str, kind: type[M], kept: list[Any],
                   keep: Callable[[M], None]) -> None:  # fmt: skip
        """Decode each sample on ``key`` as ``kind`` and ``keep`` it (into ``kept``, the list
        :attr:`watched` names for ``key``) under the lock, waking every waiter."""
        self.watched[key] = kept

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = decode(sample.payload.to_bytes(), kind)
            except MessageError:
                return
            with self._changed:
                keep(message)
                self._changed.notify_all()

        self.session.declare_subscriber(key, on_sample)

    def until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """True once ``predicate()`` holds (checked at each sample, at least every 0.1 s),
        False after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.1))
            return True

    def copy(self, samples: list[T]) -> list[T]:
        """A copy of a watched list, taken while no sample is being added."""
        with self._changed:
            return list(samples)

    def put(self, key: str, payload: bytes) -> None:
        """Publish raw bytes on ``key``; blocks rather than drop a sample when Zenoh's queue
        is full (a burst of large payloads)."""
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
