"""What a node process starts with: its own config, its Zenoh session and its log level.

A node's ``main`` builds one from its command line, over a base that the deployment file gave
(``sspql <node> --config FILE``, loaded in the ``sspql`` layer) or the node's defaults, so
there is one implementation of each node's options and flags always win over the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

from interfaces.session import ZenohConfig

C = TypeVar("C")


@dataclass(frozen=True)  # no slots: a slotted frozen generic cannot be built as NodeSetup[X]()
class NodeSetup(Generic[C]):
    """A node's configuration (``config``), Zenoh session and log level (a logging name)."""

    config: C
    zenoh: ZenohConfig
    log_level: str = "INFO"
