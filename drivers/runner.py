"""The loop every driver node runs: Zenoh node + lifecycle + the driver's read/write cycle.

:func:`run_driver` opens the node (liveliness token, validated inputs, status, signals),
brings the component through configure and activate, then alternates the component's
``cycle`` (device I/O, publishing) with the node's events (commands) until a stop is
requested. A transition or cycle that raises sends the lifecycle to ``error``: the
component's ``on_error`` makes the device safe, and the loop configures it again after
``retry_s`` (an unplugged adapter comes back by itself). On the way out the lifecycle is shut
down (motors idle, device closed) before the session closes.

:func:`serve` is the tail of every driver's ``main``: the same loop under systemd's notify
protocol (READY once the node is declared, WATCHDOG from the loop, STATUS with the node's
state line, STOPPING on the way out). :func:`load_setup` reads a driver's part of a
deployment file the way :mod:`sspql.config` reads the whole (drivers may not import it).
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import msgspec

from drivers.lifecycle import Component, Lifecycle, State
from interfaces.keys import Keys
from interfaces.session import (
    DEFAULT_PORT,
    ZenohConfig,
    add_zenoh_arguments,
    loopback,
    session_for,
    zenoh_from_args,
)
from runtime.node import Event, Node, NodeHooks, configure_logging, open_node
from runtime.notify import Notifier, reporting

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
    status: Callable[[str], None] | None = None,
    retry_s: float = 1.0,
) -> State:
    """Run ``component`` as node ``name`` until SIGINT/SIGTERM or ``stop``; the final state.

    ``status`` gets the node's state line (lifecycle state and counters, about once a second).
    """
    hooks = hooks or NodeHooks()
    with open_node(zenoh, keys, name, stop=stop) as node:
        lifecycle = Lifecycle(component, name)
        component.declare(node)
        hooks.notify_ready()
        describe = reporting(lambda: f"{lifecycle.state.value}; {component.status()}", status)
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
                node.report(describe, now)
        finally:
            lifecycle.shutdown()
            node.report(lambda: f"stopped; {component.status()}", time.monotonic(), force=True)
        return lifecycle.state


def serve(make: Callable[[Keys], DriverComponent], setup: DriverSetup, name: str) -> int:
    """Run the driver ``make`` builds (for the setup's robot) as node ``name``, under
    systemd's notify protocol when systemd started it; the process's exit code."""
    configure_logging(setup.log_level)
    keys = Keys(setup.robot)
    notifier = Notifier.from_environment()
    hooks = NodeHooks(ready=notifier.ready, watchdog=notifier.kick)
    with notifier:
        try:
            run_driver(make(keys), setup.zenoh, keys, name, hooks=hooks, status=notifier.status)
        finally:
            notifier.stopping()
    return 0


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
    """Read ``robot``, the session of ``node`` (``zenoh.<node>`` or ``zenoh.default``, with
    its ``zenoh_files.<node>`` credentials file), ``drivers.<section>`` and ``logging.level``
    from a deployment TOML file; without a file, the defaults (robot ``sim``, connecting to
    127.0.0.1:7447). The Zenoh file's path is resolved like :mod:`sspql.config` resolves it
    (``$VAR`` expanded, relative to the file's directory); the driver resolves its own.

    Only these keys are read here (the whole file is validated by ``sspql config check``).
    Raises ValueError naming the file and the key on a bad value.
    """
    if path is None:
        default = ZenohConfig(connect=[loopback(DEFAULT_PORT)])
        return DriverSetup("sim", default, kind(), "INFO", Path.cwd())
    try:
        data = msgspec.toml.decode(path.read_bytes())
    except (OSError, msgspec.DecodeError) as error:
        raise ValueError(f"{path}: {error}") from None
    where = f"drivers.{section}"
    try:
        config = msgspec.convert(data.get("drivers", {}).get(section, {}), kind)
        where = "zenoh"
        sessions = msgspec.convert(data.get("zenoh", {}), dict[str, ZenohConfig])
        where = "zenoh_files"
        files = msgspec.convert(data.get("zenoh_files", {}), dict[str, str])
        where = "robot"
        robot = msgspec.convert(data.get("robot", "sim"), str)
        where = "logging.level"
        level = msgspec.convert(data.get("logging", {}).get("level", "INFO"), str)
    except (msgspec.ValidationError, ValueError) as error:
        raise ValueError(f"{path}: {where}: {error}") from None
    zenoh = session_for(sessions, files, node)
    zenoh = msgspec.structs.replace(
        zenoh, config_file=resolve_path(zenoh.config_file, path.parent)
    )
    return DriverSetup(robot, zenoh, config, level, path.parent)


@dataclass(frozen=True, slots=True)
class Device:
    """A device a driver opens: what it is (for messages, e.g. ``"CAN interface can0"``) and
    the path that exists while it is plugged in (a device node, a udev link, a network
    interface's ``/sys`` entry)."""

    what: str
    path: str

    def present(self) -> bool:
        """True if the path exists now (a link must lead somewhere)."""
        return os.path.exists(self.path)


def resolve_path(value: str, base: Path) -> str:
    """A path of a config file with ``$VAR`` / ``${VAR}`` expanded (e.g. systemd's
    ``${CREDENTIALS_DIRECTORY}``), then made relative to the file's directory ``base`` if it
    is relative (as :mod:`sspql.config` does for every path it knows); empty stays empty.

    The directories are made absolute, the last part is kept as written: a device link
    (``/dev/serial/by-id/...``, an emulator's pty link) must stay a link, followed at each
    open (:func:`drivers.devices.device_node`), not frozen to the node it named at start-up.
    """
    value = os.path.expandvars(value)
    if not value or Path(value).is_absolute():
        return value
    path = base / value
    if path.name == "..":
        return str(path.resolve())
    return str(path.parent.resolve() / path.name)


def driver_arguments(prog: str, description: str) -> argparse.ArgumentParser:
    """The options every driver node takes."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--config", type=Path, help="deployment TOML file (e.g. config/hil.toml)")
    parser.add_argument("--robot", help="robot name in the key expressions (default: the file's)")
    add_zenoh_arguments(parser)
    parser.add_argument("--log-level", help="DEBUG, INFO, WARNING or ERROR")
    return parser


def apply_overrides(setup: DriverSetup, args: argparse.Namespace) -> DriverSetup:
    """The file's setup with ``--robot``, the Zenoh options and ``--log-level`` applied (see
    :func:`interfaces.session.zenoh_from_args`)."""
    return DriverSetup(
        robot=args.robot or setup.robot,
        zenoh=zenoh_from_args(args, listens=False, base=setup.zenoh),
        section=setup.section,
        log_level=args.log_level or setup.log_level,
        base_dir=setup.base_dir,
    )
