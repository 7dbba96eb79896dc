"""Fleet members in one test process: a loopback router and members over it, pumped by hand."""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from controller.config import ControllerConfig, StateConfig
from controller.fleet.config import FleetConfig
from controller.fleet.member import FleetMember, join_fleet
from controller.learners import agent_specs, open_learners
from interfaces.session import ZenohConfig, loopback, open_session

DEADLINE_S = 10.0
FLEET = FleetConfig(name="test", members=("ra", "rb", "rc"), batch=16, snapshot_timeout_s=2.0,
                    absorb_every_s=0.01)

Step = tuple[int, int, float, int, bool]


@contextlib.contextmanager
def router(port: int, config: zenoh.Config | None = None) -> Iterator[zenoh.Session]:
    """A Zenoh router on 127.0.0.1:``port`` in this process."""
    if config is None:
        config = zenoh.Config()
        for key, value in (("mode", "router"), ("listen/endpoints", [loopback(port)]),
                           ("scouting/multicast/enabled", False),
                           ("scouting/gossip/enabled", False)):
            config.insert_json5(key, json.dumps(value))
    with zenoh.open(config) as session:
        yield session


def client(port: int, config_file: str = "") -> zenoh.Session:
    """A client session of the router on ``port`` (with a credentials file, if given)."""
    return open_session(ZenohConfig(mode="client", connect=[loopback(port)],
                                    config_file=config_file))


@contextlib.contextmanager
def member(robot: str, port: int, state: Path | None = None, fleet: FleetConfig = FLEET,
           config_file: str = "") -> Iterator[FleetMember]:
    """The fleet member of ``robot``'s controller (learning in memory, or durable in
    ``state``), joined through the router on ``port``."""
    specs = agent_specs(ControllerConfig())
    with (
        open_learners(specs, StateConfig(dir=str(state)) if state else None) as learners,
        client(port, config_file) as session,
        join_fleet(fleet, robot, session, learners, str(state) if state else None) as joined,
    ):
        assert isinstance(joined, FleetMember)
        yield joined


def steps(seed: int, count: int) -> list[Step]:
    """Seeded transitions of the approach learner (432 states, 4 actions)."""
    rng = np.random.default_rng(seed)
    return [(int(rng.integers(432)), int(rng.integers(4)), float(rng.normal()),
             int(rng.integers(432)), bool(rng.random() < 0.1)) for _ in range(count)]


def learn(m: FleetMember, transitions: Sequence[Step]) -> None:
    """``m``'s robot learns ``transitions`` itself (approach), then sends them."""
    for step in transitions:
        m.learners.approach.observe(*step)
    m.flush()


def agent(m: FleetMember, subtask: str = "approach") -> Any:
    """The bare agent of a member's learner."""
    learner = getattr(m.learners, subtask).agent  # inside Sharing
    return getattr(learner, "agent", learner)  # inside a DurableLearner


def pump_until(members: Sequence[FleetMember], done: Callable[[], bool], what: str) -> None:
    """Pump every member until ``done()``, failing after :data:`DEADLINE_S`."""
    deadline = time.monotonic() + DEADLINE_S
    while not done():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        for m in members:
            m.pump(time.monotonic())
        time.sleep(0.002)


def exchange(a: FleetMember, b: FleetMember, from_a: int, from_b: int) -> None:
    """``a`` and ``b`` each learn their own seeded transitions (``from_a`` of seed 0, ``from_b``
    of seed 1) and take in each other's: pumped until both counts arrived."""
    learn(a, steps(0, from_a))
    learn(b, steps(1, from_b))
    pump_until([a, b], lambda: b.stats.absorbed.get(a.robot) == from_a
               and a.stats.absorbed.get(b.robot) == from_b, "sharing")


def visits(m: FleetMember) -> np.ndarray:
    """``N(s, a)`` of a member's approach model."""
    return np.array(agent(m).model.visits)
