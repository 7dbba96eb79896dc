"""Fixtures shared by every test: free loopback ports and processes that are always ended
(helpers that are not fixtures are in ``support``)."""

from __future__ import annotations

import signal
from collections.abc import Iterator

import pytest
from support.processes import ProcessGroup

from runtime.processes import free_port


def pytest_configure(config: pytest.Config) -> None:
    """Give SIGINT its default handler when the suite was started with it ignored (a
    non-interactive shell's ``cmd &`` does that, and exec passes it on): the tests that stop a
    child with SIGINT need the child to hear it, and a handled signal reverts to the default
    in a child, an ignored one stays ignored."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def processes() -> Iterator[ProcessGroup]:
    """Children started through this fixture are killed when the test ends, pass or fail."""
    group = ProcessGroup()
    try:
        yield group
    finally:
        group.kill_all()


@pytest.fixture
def loopback_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return free_port()
