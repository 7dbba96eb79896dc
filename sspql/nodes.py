"""Every node's process with ``--config FILE``: one loader hands each process its section.

The nodes own their options (``controller.cli.parse_args``, ``sim.base_node.parse_args``,
``drivers.runner.parse_driver_args``) but may not import this layer, so the deployment file
is read here, one way for every process: ``--config FILE`` is decoded and validated whole by
:func:`sspql.config.load` (refused with the file, key path and what was expected), the
process's part of it (:data:`SECTIONS`: its configuration, its session
``Deployment.zenoh_for(name)``, ``logging.level``, and what the deployment wires it with)
becomes the base of its ``main(argv, base, parents=...)``, and any option also given on the
command line replaces its value. Without ``--config`` the process runs from its options and
defaults alone.

Deployed (``systemd/sspql-controller.service``, ``sspql-driver@.service``)::

    sspql controller --config /etc/sspql/robot.toml
    sspql driver can-base --config /etc/sspql/robot.toml

Simulated, as two processes::

    sspql sim-base --config config/sim.toml &
    sspql controller --config config/sim.toml --episodes 10
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.cli import DRIVERS
from drivers.runner import DriverSetup
from runtime.commands import dispatch
from runtime.setup import NodeSetup
from sspql.config import DRIVER_NODES, ConfigError, Deployment, load


def config_option() -> argparse.ArgumentParser:
    """The ``--config FILE`` option, as a parent parser of a node's own parser."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument(
        "--config", type=Path, metavar="FILE",
        help="deployment TOML file (e.g. config/sim.toml); the other "
        "options override its values"
    )
    return parser


def _controller(deployment: Deployment) -> NodeSetup[Any]:
    from controller import cli as controller_cli  # each process imports only its own node

    config = deployment.controller
    return controller_cli.ControllerSetup(config, deployment.zenoh_for(config.name),
                                          deployment.logging.level, deployment.wiring())


def _sim_base(deployment: Deployment) -> NodeSetup[Any]:
    if deployment.sim is None:
        raise ValueError("this deployment has no [sim] base to run")
    config = deployment.sim_base()
    return NodeSetup(config, deployment.zenoh_for(config.name), deployment.logging.level)


def _driver(section: str) -> Callable[[Deployment], NodeSetup[Any]]:
    """The setup of the driver of table ``drivers.<section>``."""

    def setup(deployment: Deployment) -> NodeSetup[Any]:
        config = getattr(deployment.drivers, section)
        if config is None:
            raise ValueError(f"this deployment has no [drivers.{section}] to run")
        return DriverSetup(config, deployment.zenoh_for(DRIVER_NODES[section]),
                           deployment.logging.level, robot=deployment.robot)

    return setup


def _hil_world(deployment: Deployment) -> NodeSetup[Any]:
    from sim.emulators import hil

    drivers = deployment.drivers
    if drivers.can_base is None or drivers.sonar is None or drivers.camera is None:
        raise ValueError("the HIL world emulates the hardware of [drivers.can_base], "
                         "[drivers.sonar] and [drivers.camera]: all three are needed")
    hardware = hil.HardwareConfig(drivers.can_base, drivers.sonar, drivers.camera)
    return DriverSetup(hardware, deployment.zenoh_for(hil.NAME), deployment.logging.level,
                       robot=deployment.robot)


SECTIONS: dict[str, Callable[[Deployment], NodeSetup[Any]]] = {
    "controller": _controller,
    "sim-base": _sim_base,
    **{node: _driver(section) for section, node in DRIVER_NODES.items()},
    "hil-world": _hil_world,
}
"""Process name -> its part of a deployment (ValueError when the deployment has none)."""


def run(prog: str, process: str, main: Callable[..., int], argv: list[str]) -> int:
    """Run ``main(argv, base, parents=[--config])``, ``base`` being process ``process``'s
    part of the deployment of ``--config`` in ``argv`` (None without one); exits with
    status 2 and the loader's message when the file is refused."""
    known, _ = config_option().parse_known_args(argv)
    base = None
    if known.config is not None:
        try:
            deployment = load(known.config)
            try:
                base = SECTIONS[process](deployment)
            except ValueError as error:
                raise ConfigError(f"{known.config}: {error}") from None
        except ConfigError as error:
            print(f"{prog}: {error}", file=sys.stderr)
            raise SystemExit(2) from None
    return main(argv, base, parents=[config_option()])


def controller_main(argv: list[str]) -> int:
    """``sspql controller [--config FILE] [options]``."""
    from controller import cli as controller_cli

    return run("sspql controller", "controller", controller_cli.main, argv)


def sim_base_main(argv: list[str]) -> int:
    """``sspql sim-base [--config FILE] [options]``."""
    from sim import base_node

    return run("sspql sim-base", "sim-base", base_node.main, argv)


def driver_main(argv: list[str]) -> int:
    """``sspql driver <name> [--config FILE] [options]``."""
    return dispatch("sspql driver", DRIVERS, argv,
                    call=lambda name, main, rest: run(f"sspql driver {name}", name, main, rest))


def emulator_main(argv: list[str]) -> int:
    """``sspql emulator <name> [--config FILE] [options]``."""
    from sim.emulators.cli import EMULATORS

    return dispatch("sspql emulator", EMULATORS, argv,
                    call=lambda name, main, rest: run(f"sspql emulator {name}", name, main, rest))
