"""The loop every driver node runs: Zenoh node + lifecycle + the driver's read/write cycle.

:func:`run_driver` opens the node (liveliness token, validated inputs, status, signals) and
serves it with the nodes' loop (:func:`runtime.node.serve`): it brings the component
through configure and activate, then alternates the component's ``cycle`` (device I/O,
publishing) with the node's events (commands) until a stop is requested. A transition or
cycle that raises sends the lifecycle to ``error``: the component's ``on_error`` makes the
device safe, and the loop configures it again after ``retry_s`` (an unplugged adapter comes
back by itself). On the way out the lifecycle is shut down (motors idle, device closed)
before the session closes.

:func:`driver_main` makes every driver's ``main``: the same loop under systemd's
notify protocol (READY once the node is declared, WATCHDOG from the loop, STATUS with the
node's state line, STOPPING on the way out); :func:`parse_driver_args` its options, over its
part of the deployment file that :mod:`sspql.nodes` hands it (drivers may not import that
layer).
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, Self, TypeVar

from drivers.lifecycle import Component, Lifecycle, State
from interfaces.keys import Keys
from interfaces.session import ZenohConfig
from runtime.node import (
    POLL_S,
    Event,
    Node,
    NodeHooks,
    configure_logging,
    open_node,
    serve,
    supervised,
)
from runtime.setup import NodeSetup, add_node_arguments, session_and_level

log = logging.getLogger(__name__)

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


class _Driver:
    """A driver component and its lifecycle as the nodes' loop serves them: configure and
    activate (again ``retry_s`` after a failure), then the component's cycle."""

    def __init__(self, component: DriverComponent, node: Node, name: str, retry_s: float) -> None:
        self.component = component
        self.node = node
        self.lifecycle = Lifecycle(component, name)
        self.retry_s = retry_s
        self.next_attempt = 0.0

    @property
    def finished(self) -> bool:
        return self.lifecycle.state is State.FINALIZED

    @property
    def state(self) -> str:
        return f"{self.lifecycle.state.value}; {self.component.status()}"

    def work(self, now: float) -> float:
        """Bring the component up when an attempt is due, or run its cycle while active; how
        long the loop may wait for events."""
        lifecycle = self.lifecycle
        if lifecycle.state is State.UNCONFIGURED and now >= self.next_attempt:
            try:
                lifecycle.configure()
                lifecycle.activate()
            except Exception:  # the lifecycle logged it and made the device safe
                self.next_attempt = now + self.retry_s
        elif lifecycle.state is State.ACTIVE:
            try:
                return self.component.cycle(self.node, now)
            except Exception as error:
                lifecycle.fail(error)
                self.next_attempt = now + self.retry_s
        return POLL_S

    def handle(self, event: Event, now: float) -> None:
        self.component.handle(event, now)

    def close(self, now: float) -> None:
        self.lifecycle.shutdown()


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
    """Run ``component`` as node ``name`` until SIGINT/SIGTERM or ``stop``; the final state.

    :func:`runtime.node.serve` runs the loop; the node's state line is the lifecycle state
    and the component's counters.
    """
    with open_node(zenoh, keys, name, stop=stop) as node:
        driver = _Driver(component, node, name, retry_s)
        component.declare(node)
        serve(node, driver, hooks)
        return driver.lifecycle.state


C = TypeVar("C")


@dataclass(frozen=True)
class DriverSetup(NodeSetup[C]):
    """What a driver process runs with: its section of the deployment (its paths resolved),
    its Zenoh session and log level, and the robot's name in the keys."""

    robot: str = "sim"


def parse_driver_args(
    prog: str,
    description: str,
    argv: Sequence[str],
    base: DriverSetup[C] | None,
    default: Callable[[], C],
    *,
    parents: Sequence[argparse.ArgumentParser] = (),
    options: Callable[[argparse.ArgumentParser], None] | None = None,
) -> tuple[DriverSetup[C], argparse.Namespace]:
    """A driver's setup from its command line: ``--robot``, the Zenoh options and
    ``--log-level`` over ``base`` (its part of a deployment file, :mod:`sspql.nodes`), or
    without one over ``default()`` (robot ``sim``, connecting to 127.0.0.1:7447).
    ``options`` adds the process's own options; ``parents`` those handled by the caller
    (``--config``)."""
    parser = argparse.ArgumentParser(prog=prog, description=description, parents=list(parents))
    add_node_arguments(parser)
    if options is not None:
        options(parser)
    args = parser.parse_args(argv)
    zenoh, level = session_and_level(args, base, listens=False)
    robot = args.robot or (base.robot if base else "sim")
    return DriverSetup(base.config if base else default(), zenoh, level, robot=robot), args


class DriverConfig(Protocol):
    """A driver's configuration: its paths can be made relative to a folder."""

    def resolved(self, base: Path) -> Self: ...


D = TypeVar("D", bound=DriverConfig)


def driver_main(
    name: str, doc: str | None, kind: type[D], make: Callable[[D, Keys], DriverComponent]
) -> Callable[..., int]:
    """The ``main(argv, base=None, *, parents=())`` of driver node ``name`` (``sspql driver
    <name>``, its help the first line of ``doc``): its setup from the command line
    (:func:`parse_driver_args`) over ``base``, its part of the deployment file
    (:mod:`sspql.nodes`, paths resolved), or the defaults of ``kind`` (paths relative to the
    working directory); then the driver ``make`` builds (from its config, for the setup's
    robot) run under systemd's notify protocol when systemd started it."""
    prog = f"sspql driver {name}"
    description = (doc or prog).split("\n")[0]

    def main(
        argv: list[str],
        base: DriverSetup[D] | None = None,
        *,
        parents: Sequence[argparse.ArgumentParser] = (),
    ) -> int:
        setup, _ = parse_driver_args(prog, description, argv, base,
                                     lambda: kind().resolved(Path.cwd()), parents=parents)
        configure_logging(setup.log_level)
        keys = Keys(setup.robot)
        with supervised() as hooks:
            run_driver(make(setup.config, keys), setup.zenoh, keys, name, hooks=hooks)
        return 0

    return main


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
