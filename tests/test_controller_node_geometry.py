"""The controller's sonar guard: the ring geometry asked from its queryable at start-up, the
guard built from it (or no guard, with a warning, when nobody answers in time, until a late
answer turns it on)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator

import pytest
from support.nodes import node_pair

from controller.config import ControllerConfig, Wiring
from controller.learners import agent_specs, open_learners
from controller.node import Controller, fetch_sonar_geometry, make_task
from controller.task import GuardConfig
from interfaces.messages import SonarGeometry
from runtime.node import Node

GEOMETRY = SonarGeometry(angles=[0.0, 1.5, 3.14159], beam_width=0.2, min_range=0.1,
                         max_range=5.0)


@pytest.fixture
def nodes(loopback_port: int) -> Iterator[tuple[Node, Node]]:
    """A listening "sonar" node and a connected "controller" node, both closed at the end."""
    with node_pair(loopback_port, "sonar", "controller") as pair:
        yield pair


def test_the_geometry_served_later_is_fetched_and_guards_the_drives(
    nodes: tuple[Node, Node],
) -> None:
    sonar, controller = nodes
    late = threading.Timer(0.3, sonar.serve_constant, (sonar.keys.sonar_geometry, GEOMETRY))
    late.start()  # the base comes up after the controller: asked again until it answers
    try:
        geometry = fetch_sonar_geometry(controller, 10.0)
    finally:
        late.cancel()
        late.join()
    assert geometry == GEOMETRY
    config = ControllerConfig(guard=GuardConfig(stop_range=0.2))
    with open_learners(agent_specs(config), None) as learners:
        guard = make_task(config, learners, geometry).executor.guard
    assert guard is not None and guard.config.stop_range == 0.2
    assert (guard.ahead, guard.behind) == ([0], [2])


def test_no_geometry_within_the_deadline_means_no_guard_and_a_warning(
    nodes: tuple[Node, Node], caplog: pytest.LogCaptureFixture
) -> None:
    _, controller = nodes
    started = time.monotonic()
    with caplog.at_level(logging.WARNING):
        assert fetch_sonar_geometry(controller, 0.3) is None
    assert 0.3 <= time.monotonic() - started < 3.0
    assert "without the sonar guard" in caplog.text
    config = ControllerConfig()
    with open_learners(agent_specs(config), None) as learners:
        assert make_task(config, learners, None).executor.guard is None


def test_a_geometry_that_comes_after_start_up_turns_the_guard_on(
    nodes: tuple[Node, Node], caplog: pytest.LogCaptureFixture
) -> None:
    sonar, node = nodes
    config = ControllerConfig(guard=GuardConfig(stop_range=0.3))
    with open_learners(agent_specs(config), None) as learners:
        task = make_task(config, learners, None)  # started unguarded: nobody answered in time
        controller = Controller(config, Wiring(), node, task, learners)
        sonar.serve_constant(sonar.keys.sonar_geometry, GEOMETRY)  # the sonar driver, late
        deadline = time.monotonic() + 10.0
        with caplog.at_level(logging.INFO):
            while task.executor.guard is None:
                assert time.monotonic() < deadline, "the late geometry was never asked for"
                now = time.monotonic()
                controller.check(now)
                event = node.next_event(0.05)
                if event is not None:
                    controller.handle(event, time.monotonic())
        guard = task.executor.guard
        assert guard.config.stop_range == 0.3
        assert (guard.ahead, guard.behind) == ([0], [2])
        assert "sonar guard on" in caplog.text


def test_a_stop_request_ends_the_geometry_fetch_at_once(nodes: tuple[Node, Node]) -> None:
    _, controller = nodes  # nobody serves the geometry: only the stop can end the wait early
    timer = threading.Timer(0.1, controller.shutdown.request)
    timer.start()
    started = time.monotonic()
    try:
        assert fetch_sonar_geometry(controller, 20.0) is None
    finally:
        timer.join()
    assert time.monotonic() - started < 10.0
    started = time.monotonic()
    assert fetch_sonar_geometry(controller, 20.0) is None  # already stopped: at once
    assert time.monotonic() - started < 1.0
