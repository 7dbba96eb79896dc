"""What a node process starts with: its own config, its Zenoh session and its log level.

A node's ``main`` builds one from its command line, over a base that the deployment file gave
(``sspql <node> --config FILE``, loaded in the ``sspql`` layer) or the node's defaults, so
there is one implementation of each node's options and flags always win over the file.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import msgspec

from interfaces.session import ZenohConfig, add_zenoh_arguments, zenoh_from_args

C = TypeVar("C")
S = TypeVar("S", bound=msgspec.Struct)


@dataclass(frozen=True)  # no slots: a slotted frozen generic cannot be built as NodeSetup[X]()
class NodeSetup(Generic[C]):
    """A node's configuration (``config``), Zenoh session and log level (a logging name)."""

    config: C
    zenoh: ZenohConfig
    log_level: str = "INFO"


def given(config: S, args: argparse.Namespace) -> S:
    """``config`` with every field an option was given for replaced: the option whose
    ``dest`` is the field's name, when its value is not None (its default). The one way a
    node's options override its base, so an option is named once, where it is declared."""
    changes = {
        name: value
        for name in config.__struct_fields__
        if (value := getattr(args, name, None)) is not None
    }
    return msgspec.structs.replace(config, **changes)


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every node takes: ``--robot``, its Zenoh session's, ``--log-level``."""
    parser.add_argument("--robot", help="robot name in the key expressions (default: the "
                        "deployment file's, else sim)")
    add_zenoh_arguments(parser)
    parser.add_argument("--log-level", help="DEBUG, INFO, WARNING or ERROR (default: INFO)")


def session_and_level(
    args: argparse.Namespace, base: NodeSetup[Any] | None, *, listens: bool
) -> tuple[ZenohConfig, str]:
    """The Zenoh session and log level that the options of :func:`add_node_arguments` give
    over ``base`` (None: the defaults, see :func:`interfaces.session.zenoh_from_args`)."""
    zenoh = zenoh_from_args(args, listens=listens, base=base.zenoh if base else None)
    return zenoh, args.log_level or (base.log_level if base else "INFO")
