"""A real-time controller sends each sample's command before the learning step it sets off
runs (``controller.answer_first``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
from support.nodes import node_pair

from controller.config import ControllerConfig, Wiring
from controller.learners import agent_specs, open_learners
from controller.node import Controller, make_task
from interfaces.messages import CmdVel, Message
from runtime.node import Node, Presence, Received
from sim.sensors import Camera, SonarRing, default_sonar_geometry
from sim.world import SCENARIOS, World

MAX_TICKS = 3000
"""Ticks (300 s simulated) within which the first primitives of approach end."""


class Logged:
    """A learner that notes each of its learning calls, with the tick, in ``events``."""

    def __init__(self, agent: Any, events: list[tuple[str, int]], tick: list[int]) -> None:
        self.agent, self.events, self.tick = agent, events, tick

    def act(self, s: int) -> int:
        self.events.append(("act", self.tick[0]))
        return int(self.agent.act(s))

    def observe(self, *transition: Any) -> None:
        self.events.append(("observe", self.tick[0]))
        self.agent.observe(*transition)

    def end_episode(self) -> None:
        self.events.append(("end_episode", self.tick[0]))
        self.agent.end_episode()


@pytest.fixture
def node(loopback_port: int) -> Iterator[Node]:
    with node_pair(loopback_port, "base", "controller") as (_base, controller):
        yield controller


def drive(node: Node) -> list[tuple[str, int]]:
    """A real-time controller (no simulator) against an in-process world, fed sample by
    sample until its approach learner has observed two transitions; every command sent and
    every learning call, in the order they happened."""
    config = ControllerConfig()
    wiring = Wiring(mode="realtime", sim=False, drivers=("base",))
    events: list[tuple[str, int]] = []
    tick = [0]
    published = node.publish

    def publish(key: str, message: Message) -> None:
        if isinstance(message, CmdVel):
            events.append(("command", message.tick))
        published(key, message)

    node.publish = publish  # type: ignore[method-assign]
    world, geometry = World(seed=0), default_sonar_geometry()
    sonar, camera = SonarRing(geometry, seed=1), Camera(seed=2)
    start = SCENARIOS["a"]
    world.reset(robot=start.robot, box=start.box, goal=start.goal)
    with open_learners(agent_specs(config), None) as learners:
        learners.approach = Logged(learners.approach, events, tick)
        learners.turn = Logged(learners.turn, events, tick)
        task = make_task(config, learners, geometry)
        controller = Controller(config, wiring, node, task, learners)
        controller.handle(Presence("base", True), 0.0)
        for tick[0] in range(1, MAX_TICKS):
            now = tick[0] * world.config.dt
            stamp = {"tick": tick[0], "stamp": now}
            for key, message in (
                (node.keys.sonar_ranges, sonar.scan(world)),
                (node.keys.camera_blobs, camera.observe(world)),
                (node.keys.odom, world.odometry()),  # the trigger, last
            ):
                controller.handle(Received(key, msgspec.structs.replace(message, **stamp)), now)
            controller.check(now)
            if sum(1 for name, _ in events if name == "observe") >= 2:
                return events
            command = controller.last_command
            if command is not None and command.tick == tick[0]:
                world.step(command.linear, command.angular)
            else:
                world.step(0.0, 0.0)
    raise AssertionError(f"no two learning steps within {MAX_TICKS} ticks")


def test_realtime_sends_each_samples_command_before_its_learning_step(node: Node) -> None:
    events = drive(node)
    learning_ticks = {tick for name, tick in events if name != "command"}
    assert learning_ticks, "no learning call happened"
    for tick in learning_ticks:
        first_learning = next(i for i, e in enumerate(events) if e[0] != "command" and e[1] == tick)
        commands = [i for i, e in enumerate(events) if e == ("command", tick)]
        assert commands and commands[0] < first_learning, (tick, events[-20:])
        # the step's own command (the new primitive's first) follows it
        assert commands[-1] > first_learning
