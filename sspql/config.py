"""The deployment file (``config/*.toml``): one typed, validated description of a deployment.

Each component owns its configuration struct beside its code (``ZenohConfig`` in
:mod:`interfaces.session`, ``SimBaseConfig`` in :mod:`sim.base_node`, ``CanBaseConfig`` in
:mod:`drivers.can_base`, ``ControllerConfig`` in :mod:`controller.config`, ...); this module
composes them into :class:`Deployment` and adds what belongs to the deployment as a whole:
the robot's name, the Zenoh session of each node, the state directory, logging, and checks
*across* components (the controller's speeds within the base's limits, the perceived box the
size of the simulated one, either the simulator or the drivers serving the controller).

Decoding refuses unknown keys, wrong types and out-of-range values, and says where::

    config/robot.toml: drivers.can_base.limits: LimitsConfig.max_linear must be positive, got -1.0
    config/sim.toml: controller.primitives.max_linnear: unknown key (expected one of: ...)

Relative paths in the file (``state.dir``, Zenoh ``config_file``, ``zenoh_files``, a DBC) are
relative to the directory of the file itself, so ``config/robot.toml`` and its installed copy
``/etc/sspql/robot.toml`` both find their ``zenoh/`` files next to them. ``$VAR`` in a path is
expanded (e.g. systemd's ``${CREDENTIALS_DIRECTORY}``).

``sspql config check FILE`` validates a file without starting anything: it decodes it (which
also validates the learners' parameters through :func:`controller.learning.learner_config`)
and checks what the deployment needs (:mod:`sspql.preflight`): every Zenoh file exists and is
a valid Zenoh configuration whose credentials are not the shipped examples and whose TLS
files parse, and the DBC loads. ``--devices`` also reports each configured device that is
absent (on the robot). Exit code 0 when valid, 1 with one precise message per problem.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import msgspec

from controller.config import ControllerConfig, StateConfig, Wiring
from controller.fleet.config import FleetConfig
from drivers.camera_config import CameraDriverConfig
from drivers.can_base import CanBaseConfig
from drivers.runner import Device, resolve_path
from drivers.sonar_config import SonarDriverConfig
from interfaces.keys import check_name
from interfaces.session import ZenohConfig, is_loopback, session_for
from sim.base_node import SimBaseConfig
from sspql import preflight
from sspql.explain import explain

LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


class ConfigError(ValueError):
    """A deployment file that must not be started; the text names the file and key path."""


class LoggingConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Log level of every node (logs go to stderr: journald under systemd)."""

    level: LogLevel = "INFO"


class DriversSection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The hardware drivers this deployment runs (a table absent: that driver is not run)."""

    can_base: CanBaseConfig | None = None
    sonar: SonarDriverConfig | None = None
    camera: CameraDriverConfig | None = None


DRIVER_NODES = {"can_base": "can-base", "sonar": "sonar", "camera": "camera"}
"""``drivers`` table -> the driver's node name (``sspql driver <name>``, its key in
``zenoh``)."""


class Deployment(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A whole deployment: what runs, how the nodes meet, where state lives.

    ``zenoh``: the Zenoh session of each node by node name; ``default`` applies to nodes not
    listed. ``zenoh_files``: per node, a Zenoh JSON5 file (its credentials under an ACL)
    used instead of its session's ``config_file``.
    """

    robot: str = "sim"
    zenoh: dict[str, ZenohConfig] = {}
    zenoh_files: dict[str, str] = {}
    state: StateConfig = StateConfig()
    logging: LoggingConfig = LoggingConfig()
    controller: ControllerConfig = ControllerConfig()
    sim: SimBaseConfig | None = None
    drivers: DriversSection = DriversSection()
    fleet: FleetConfig | None = None

    def __post_init__(self) -> None:
        check_name("robot", self.robot)
        nodes = set(self.nodes())
        for where in ("zenoh", "zenoh_files"):
            for node in getattr(self, where):
                if node not in nodes and not (where == "zenoh" and node == "default"):
                    raise ValueError(
                        f"{where}.{node}: no such node in this deployment (nodes: "
                        f"{', '.join(sorted(nodes))}{', default' if where == 'zenoh' else ''})"
                    )
        for node in sorted(nodes):
            _check_session(node, self.zenoh_for(node))
        if self.sim is not None and self.drivers != DriversSection():
            raise ValueError("sim and drivers both serve the controller: keep [sim] or the "
                             "[drivers.*] tables, not both")
        if self.sim is None and self.drivers.can_base is None:
            raise ValueError("nothing provides the base: add a [sim] or [drivers.can_base] table")
        if self.sim is not None and self.sim.robot not in (self.robot, SimBaseConfig().robot):
            raise ValueError(
                f"sim.robot is {self.sim.robot!r} but robot is {self.robot!r}: set the robot "
                f"name once, at the top"
            )
        self.wiring()
        self._check_speeds()
        if self.sim is not None:
            _check_equal("sim.world.box_side", self.sim.world.box_side,
                         "controller.perception.box_side", self.controller.perception.box_side)
            _check_equal("sim.camera.fov", self.sim.camera.fov,
                         "controller.perception.fov", self.controller.perception.fov)

    def nodes(self) -> Iterator[str]:
        """The node names this deployment runs: the controller, then what it waits for."""
        yield self.controller.name
        yield from self.driver_nodes()

    def driver_nodes(self) -> Iterator[str]:
        """The nodes serving the controller: the simulated base or the hardware drivers."""
        if self.sim is not None:
            yield self.sim.name
        for section, node in DRIVER_NODES.items():
            if getattr(self.drivers, section) is not None:
                yield node

    def wiring(self) -> Wiring:
        """How the controller is wired into this deployment (validated by it): the robot's
        name, the simulator's time mode (real time with the drivers), whether a simulator
        runs, the nodes serving it, the state directory and the fleet it shares with."""
        return Wiring(robot=self.robot, mode=self.sim.mode if self.sim is not None else "realtime",
                      sim=self.sim is not None, drivers=tuple(self.driver_nodes()),
                      state=self.state, fleet=self.fleet)

    def zenoh_for(self, node: str) -> ZenohConfig:
        """The Zenoh session of ``node``: its own entry or ``default``, with its file."""
        return session_for(self.zenoh, self.zenoh_files, node)

    def sim_base(self) -> SimBaseConfig:
        """The simulated base's configuration with the deployment's robot name."""
        if self.sim is None:
            raise ValueError("this deployment has no [sim] base")
        return msgspec.structs.replace(self.sim, robot=self.robot)

    def base_limits(self) -> tuple[str, float, float]:
        """(key path, max linear m/s, max angular rad/s) of the base that executes commands."""
        if self.drivers.can_base is not None:
            limits = self.drivers.can_base.limits
            return "drivers.can_base.limits", limits.max_linear, limits.max_angular
        assert self.sim is not None
        return "sim", self.sim.max_linear, self.sim.max_angular

    def _check_speeds(self) -> None:
        """The controller must not ask for more than the base executes (it would be clamped
        and every primitive would run slower than it was tuned for)."""
        where, max_linear, max_angular = self.base_limits()
        asked = {
            "controller.primitives.max_linear": (self.controller.primitives.max_linear,
                                                 max_linear, "max_linear"),
            "controller.push.speed": (self.controller.push.speed, max_linear, "max_linear"),
            "controller.primitives.max_angular": (self.controller.primitives.max_angular,
                                                  max_angular, "max_angular"),
            "controller.push.max_angular": (self.controller.push.max_angular, max_angular,
                                            "max_angular"),
            "controller.search.turn_rate": (self.controller.search.turn_rate, max_angular,
                                            "max_angular"),
        }
        for key, (value, limit, name) in asked.items():
            if value > limit:
                raise ValueError(f"{key} ({value:g}) exceeds the base's limit {where}.{name} "
                                 f"({limit:g}): the base would clamp it")


def _check_session(node: str, session: ZenohConfig) -> None:
    """A node's session must reach the others, on loopback unless remote access is meant."""
    if not (session.listen or session.connect):
        raise ValueError(f"zenoh.{node}: the node neither listens nor connects; with "
                         "multicast scouting off it would meet no other node")
    for endpoint in (*session.listen, *session.connect):
        try:
            local = is_loopback(endpoint)
        except ValueError as error:
            raise ValueError(f"zenoh.{node}: {error}") from None
        if not local and not session.allow_remote:
            raise ValueError(f"zenoh.{node}: endpoint {endpoint!r} is not on loopback; set "
                             "allow_remote = true (with an ACL or TLS config_file) to use it")


def _check_equal(key: str, value: float, other_key: str, other: float) -> None:
    if not math.isclose(value, other, rel_tol=1e-9):
        raise ValueError(f"{key} ({value:g}) differs from {other_key} ({other:g}): they "
                         "describe the same thing")


# ------------------------------------------------------------------------------- loading


def load(path: Path | str) -> Deployment:
    """Decode and validate a deployment file; relative paths become relative to its folder.

    Raises :class:`ConfigError` naming the file, the key path and what was expected.
    """
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as error:
        raise ConfigError(f"{path}: cannot read: {error.strerror}") from None
    try:
        deployment = msgspec.toml.decode(text, type=Deployment)
    except msgspec.ValidationError as error:
        raise ConfigError(f"{path}: {explain(error, msgspec.toml.decode(text), Deployment)}"
                          ) from None
    except msgspec.DecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return _resolve_paths(deployment, path.parent)


def _resolve_paths(deployment: Deployment, base: Path) -> Deployment:
    """Make the file's relative paths relative to ``base`` (the file's directory)."""

    def resolve(value: str) -> str:
        return resolve_path(value, base)

    zenoh = {
        node: msgspec.structs.replace(session, config_file=resolve(session.config_file))
        for node, session in deployment.zenoh.items()
    }
    files = {node: resolve(file) for node, file in deployment.zenoh_files.items()}
    state = msgspec.structs.replace(deployment.state, dir=resolve(deployment.state.dir))
    controller = msgspec.structs.replace(
        deployment.controller, episodes_file=resolve(deployment.controller.episodes_file))
    drivers = msgspec.structs.replace(deployment.drivers, **{
        section: config.resolved(base) for section in DRIVER_NODES
        if (config := getattr(deployment.drivers, section)) is not None
    })
    return msgspec.structs.replace(deployment, zenoh=zenoh, zenoh_files=files, state=state,
                                   controller=controller, drivers=drivers)


# ------------------------------------------------------------------------------- checking


def check(path: Path | str) -> Deployment:
    """Everything ``sspql config check`` verifies, short of starting a node (and of looking
    for the :func:`devices`)."""
    deployment = load(path)
    for node in deployment.nodes():
        file = deployment.zenoh_for(node).config_file
        if file:
            try:
                preflight.check_zenoh_file(Path(file))
            except ValueError as error:
                raise ConfigError(f"{path}: Zenoh file of node {node}: {error}") from None
    if deployment.drivers.can_base is not None:
        try:
            preflight.check_dbc(deployment.drivers.can_base.dbc)
        except ValueError as error:
            raise ConfigError(f"{path}: drivers.can_base.dbc: {error}") from None
    return deployment


def devices(deployment: Deployment) -> list[tuple[str, Device]]:
    """The devices the deployment's drivers open, each with its key path in the file (a CAN
    bus with no local device, e.g. ``virtual``, has none)."""
    drivers = deployment.drivers
    found: list[tuple[str, Device | None]] = []
    if drivers.can_base is not None:
        found.append(("drivers.can_base.bus", drivers.can_base.hardware()))
    if drivers.sonar is not None:
        found.append(("drivers.sonar.port", drivers.sonar.hardware()))
    if drivers.camera is not None:
        found.append(("drivers.camera.device", drivers.camera.hardware()))
    return [(key, device) for key, device in found if device is not None]


def summary(deployment: Deployment) -> str:
    """One line about a valid deployment, for ``config check``."""
    return (f"robot {deployment.robot!r}; nodes: {', '.join(deployment.nodes())}; "
            f"state in {deployment.state.dir}")


def main(argv: list[str]) -> int:
    """``sspql config check [--devices] FILE...``: exit 0 if every file is valid (and, with
    ``--devices``, every configured device present), else 1."""
    parser = argparse.ArgumentParser(prog="sspql config", description="check deployment files")
    commands = parser.add_subparsers(dest="command", required=True)
    checker = commands.add_parser("check", help="validate without starting anything")
    checker.add_argument("files", nargs="+", type=Path, metavar="FILE")
    checker.add_argument("--devices", action="store_true",
                         help="also report each configured device that is absent (on the robot)")
    args = parser.parse_args(argv)
    status = 0
    for file in args.files:
        try:
            deployment = check(file)
        except ConfigError as error:
            print(error, file=sys.stderr)
            status = 1
            continue
        configured = devices(deployment) if args.devices else []
        missing = preflight.absent(configured)
        for line in missing:
            print(f"{file}: {line}", file=sys.stderr)
        if missing:
            status = 1
            continue
        present = ", ".join(device.what for _, device in configured)
        print(f"{file}: OK ({summary(deployment)}"
              f"{f'; devices present: {present}' if present else ''})")
    return status
