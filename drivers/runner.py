"""The loop every driver node runs: Zenoh node + lifecycle + the driver's read/write cycle.

:func:`run_driver` opens the node (liveliness token, validated inputs, status, signals),
brings the component through configure and activate, then alternates the component's
``cycle`` (device I/O, publishing) with the node's events (commands) until a stop is
requested. A transition or cycle that raises sends the lifecycle to ``error``: the
component's ``on_error`` makes the device safe, and the loop configures it again after
``retry_s`` (an unplugged adapter comes back by itself). On the way out the lifecycle is shut
down (motors idle, device closed) before the session closes.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import msgspec

from drivers.lifecycle import Component, Lifecycle, State
from interfaces.keys import Keys
from interfaces.node import Event, Node, NodeHooks, open_node
from interfaces.session import ZenohConfig

log = logging.getLogger(__name__)

POLL_S = 0.05
"""Longest wait for an event while nothing else is due."""


class DriverComponent(Component, Protocol):
    """A driver the runner can run: lifecycle callbacks plus the node-facing parts."""

    def declare(self, node: Node) -> None:
        """Declare subscriptions and queryables (once, before configure)."""

    def handle(self, event: Event, now: float) -> None:
        """Act on one validated event (any lifecycle state: ignore what does not apply)."""

    def cycle(self, node: Node, now: float) -> float:
        """One read/write pass while active; returns how long the loop may wait for events."""

    def status(self) -> str:
        """A one-line summary of counters for the node's status."""


def run_driver(
    component: DriverComponent,
    zenoh: ZenohConfig,
    keys: Keys,
    name: str,
    *,
    stop: threading.Event | None = None,
    hooks: NodeHooks | None = None,
    retry_s: float = 1.0,
) -> State:
    """Run ``component`` as node ``name`` until SIGINT/SIGTERM or ``stop``; the final state."""
    hooks = hooks or NodeHooks()
    with open_node(zenoh, keys, name, stop=stop) as node:
        lifecycle = Lifecycle(component, name)
        component.declare(node)
        hooks.notify_ready()
        next_attempt = 0.0
        try:
            while not node.stopping and lifecycle.state is not State.FINALIZED:
                hooks.kick()
                now = time.monotonic()
                wait = POLL_S
                if lifecycle.state is State.UNCONFIGURED and now >= next_attempt:
                    try:
                        lifecycle.configure()
                        lifecycle.activate()
                    except Exception:  # the lifecycle logged it and made the device safe
                        next_attempt = now + retry_s
                elif lifecycle.state is State.ACTIVE:
                    try:
                        wait = component.cycle(node, now)
                    except Exception as error:
                        lifecycle.fail(error)
                        next_attempt = now + retry_s
                event = node.next_event(max(0.0, min(wait, POLL_S)))
                if event is not None:
                    component.handle(event, time.monotonic())
                node.report(lambda: f"{lifecycle.state.value}; {component.status()}", now)
        finally:
            lifecycle.shutdown()
            node.report(lambda: f"stopped; {component.status()}", time.monotonic(), force=True)
        return lifecycle.state


S = TypeVar("S", bound=msgspec.Struct)


@dataclass(frozen=True, slots=True)
class DriverSetup:
    """What a driver node takes from a deployment file."""

    robot: str
    zenoh: ZenohConfig
    section: Any
    log_level: str
    base_dir: Path


def load_setup(path: Path | None, section: str, kind: type[S], node: str) -> DriverSetup:
    """Read ``robot``, ``zenoh.<node>`` (or ``zenoh.default``), ``drivers.<section>`` and
    ``logging.level`` from a deployment TOML file; without a file, the defaults.

    Only these keys are read here (the whole file is validated by ``sspql config check``).
    Raises ValueError naming the file and the section on a bad value.
    """
    if path is None:
        return DriverSetup("sim", ZenohConfig(), kind(), "INFO", Path.cwd())
    try:
        data = msgspec.toml.decode(path.read_bytes())
    except (OSError, msgspec.DecodeError) as error:
        raise ValueError(f"{path}: {error}") from None
    sessions = data.get("zenoh", {})
    where = f"drivers.{section}"
    try:
        config = msgspec.convert(data.get("drivers", {}).get(section, {}), kind)
        where = f"zenoh.{node}"
        zenoh = msgspec.convert(sessions.get(node, sessions.get("default", {})), ZenohConfig)
        where = "robot"
        robot = msgspec.convert(data.get("robot", "sim"), str)
        where = "logging.level"
        level = msgspec.convert(data.get("logging", {}).get("level", "INFO"), str)
    except (msgspec.ValidationError, ValueError) as error:
        raise ValueError(f"{path}: {where}: {error}") from None
    return DriverSetup(robot, zenoh, config, level, path.parent)


def resolve_path(value: str, base: Path) -> str:
    """A relative path of a config file made relative to the file's directory ``base``
    (as :mod:`sspql.config` does for every path it knows); empty and absolute stay."""
    if not value or Path(value).is_absolute():
        return value
    return str((base / value).resolve())


def driver_arguments(prog: str, description: str) -> argparse.ArgumentParser:
    """The options every driver node takes."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--config", type=Path, help="deployment TOML file (e.g. config/hil.toml)")
    parser.add_argument("--robot", help="robot name in the key expressions (default: the file's)")
    parser.add_argument("--connect", action="append", help="Zenoh endpoint to connect to")
    parser.add_argument("--listen", action="append", help="Zenoh endpoint to listen on")
    parser.add_argument("--log-level", help="DEBUG, INFO, WARNING or ERROR")
    return parser


def apply_overrides(setup: DriverSetup, args: argparse.Namespace) -> DriverSetup:
    """The file's setup with ``--robot``, ``--connect``, ``--listen``, ``--log-level`` applied."""
    zenoh = setup.zenoh
    if args.connect or args.listen:
        zenoh = msgspec.structs.replace(zenoh, connect=args.connect or [], listen=args.listen or [])
    return DriverSetup(
        robot=args.robot or setup.robot,
        zenoh=zenoh,
        section=setup.section,
        log_level=args.log_level or setup.log_level,
        base_dir=setup.base_dir,
    )
