"""Fixtures shared by every test: free loopback ports and processes that are always ended
(helpers that are not fixtures are in ``support``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from support.processes import ProcessGroup

from runtime.processes import free_port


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
