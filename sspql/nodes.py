"""``sspql controller`` and ``sspql sim-base`` with ``--config FILE``: a deployment file as the
base of the node's options.

The nodes own their options (``controller.cli.parse_args``, ``sim.base_node.parse_args``)
but may not import this layer, so the deployment file is read here: ``--config FILE`` is
decoded and validated whole by :func:`sspql.config.load` (refused with the file, key path and
what was expected), the node's part of it (``Deployment.controller`` and its ``wiring()``, or
``Deployment.sim_base()``, its session ``Deployment.zenoh_for(name)``, ``logging.level``)
becomes the base, and any option also given on the command line replaces its value. Without
``--config`` the node runs from its options and defaults alone, exactly as before.

Deployed (``systemd/sspql-controller.service``)::

    sspql controller --config /etc/sspql/robot.toml

Simulated, as two processes::

    sspql sim-base --config config/sim.toml &
    sspql controller --config config/sim.toml --episodes 10
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from controller import cli as controller_cli
from sim import base_node
from sspql.config import ConfigError, Deployment, load


def config_option() -> argparse.ArgumentParser:
    """The ``--config FILE`` option, as a parent parser of a node's own parser."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument(
        "--config", type=Path, metavar="FILE",
        help="deployment TOML file (e.g. config/sim.toml); the other "
        "options override its values"
    )
    return parser


def _deployment(prog: str, argv: list[str]) -> Deployment | None:
    """The deployment of ``--config`` in ``argv`` (None without one); exits with status 2
    and the loader's message when the file is refused."""
    known, _ = config_option().parse_known_args(argv)
    if known.config is None:
        return None
    try:
        deployment = load(known.config)
        if prog == "sspql sim-base" and deployment.sim is None:
            raise ConfigError(f"{known.config}: this deployment has no [sim] base to run")
    except ConfigError as error:
        print(f"{prog}: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return deployment


def controller_main(argv: list[str]) -> int:
    """``sspql controller [--config FILE] [options]``."""
    deployment = _deployment("sspql controller", argv)
    base = None
    if deployment is not None:
        config = deployment.controller
        base = controller_cli.ControllerSetup(config, deployment.zenoh_for(config.name),
                                              deployment.logging.level, deployment.wiring())
    return controller_cli.main(argv, base, parents=[config_option()])


def sim_base_main(argv: list[str]) -> int:
    """``sspql sim-base [--config FILE] [options]``."""
    deployment = _deployment("sspql sim-base", argv)
    base = None
    if deployment is not None:
        config = deployment.sim_base()
        base = base_node.SimBaseSetup(config, deployment.zenoh_for(config.name),
                                      deployment.logging.level)
    return base_node.main(argv, base, parents=[config_option()])
