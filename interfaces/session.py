"""Zenoh session set-up from configuration: loopback only unless configured otherwise.

A default Zenoh peer listens on every interface and finds peers by multicast; a robot's
control network must not. :func:`zenoh_config` therefore always sets the endpoints
explicitly, turns multicast scouting and gossip off, and refuses endpoints off the loopback
interface unless ``allow_remote`` says the deployment means it (e.g. a router on the robot's
LAN, with the ACL and TLS of a Zenoh configuration file loaded through ``config_file``).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import msgspec
import zenoh

DEFAULT_PORT = 7447
"""Zenoh's customary port; the sim base listens on it unless told otherwise."""

LOOPBACK_HOSTS = frozenset({"localhost"})
"""Host names accepted as loopback besides literal 127.0.0.0/8 and ::1 addresses."""

RETRY_PERIOD_MS = 100
"""First reconnect delay: short, because data published before the route exists is lost."""


class ZenohConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How a node joins the Zenoh network.

    ``listen`` / ``connect`` are Zenoh endpoints such as ``tcp/127.0.0.1:7447``. Settings
    here override the same keys of ``config_file`` (a Zenoh JSON5 file, for ACL or TLS).
    ``low_latency`` selects Zenoh's low-latency transport (every peer must agree on it).
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = []
    connect: list[str] = []
    config_file: str = ""
    allow_remote: bool = False
    low_latency: bool = False


def endpoint_host(endpoint: str) -> str:
    """The host part of a Zenoh endpoint ``proto/host:port[#config]``; ValueError if malformed."""
    proto, sep, address = endpoint.partition("/")
    if not sep or not proto or not address:
        raise ValueError(f"Zenoh endpoint {endpoint!r} is not of the form proto/host:port")
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"Zenoh endpoint {endpoint!r} has no host:port")
    if not 0 < int(port) < 65536:
        raise ValueError(f"Zenoh endpoint {endpoint!r}: port {port} is outside 1..65535")
    return host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    """True if ``endpoint`` names the loopback interface (127.0.0.0/8, ::1 or localhost)."""
    host = endpoint_host(endpoint)
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def loopback(port: int) -> str:
    """The TCP endpoint on 127.0.0.1 at ``port``."""
    if not 0 < port < 65536:
        raise ValueError(f"port {port} is outside 1..65535")
    return f"tcp/127.0.0.1:{port}"


def zenoh_config(config: ZenohConfig) -> zenoh.Config:
    """The ``zenoh.Config`` for ``config``; ValueError on a non-loopback endpoint unless allowed."""
    for endpoint in (*config.listen, *config.connect):
        if not config.allow_remote and not is_loopback(endpoint):
            raise ValueError(
                f"Zenoh endpoint {endpoint!r} is not on loopback; set allow_remote to use it"
            )
    if config.config_file:
        path = Path(config.config_file)
        if not path.is_file():
            raise ValueError(f"Zenoh config_file {str(path)!r} does not exist")
        conf = zenoh.Config.from_file(str(path))
    else:
        conf = zenoh.Config()
    settings: dict[str, object] = {
        "mode": config.mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": list(config.listen),
        "connect/endpoints": list(config.connect),
        "connect/retry": {"period_init_ms": RETRY_PERIOD_MS},
    }
    if config.low_latency:
        settings["transport/unicast/lowlatency"] = True
        settings["transport/unicast/qos/enabled"] = False
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(config: ZenohConfig) -> zenoh.Session:
    """Open a Zenoh session for ``config``; use it in a ``with`` block so it is always closed."""
    return zenoh.open(zenoh_config(config))


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The Zenoh options every node's command line shares."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--listen", action="append", default=[], help="endpoint to listen on")
    group.add_argument("--connect", action="append", default=[], help="endpoint to connect to")
    group.add_argument("--zenoh-config", default="", help="Zenoh JSON5 file (ACL, TLS, router)")
    group.add_argument(
        "--low-latency", action="store_true", help="Zenoh's low-latency transport (all peers)"
    )


def zenoh_from_args(
    args: argparse.Namespace, *, listens: bool, base: ZenohConfig | None = None
) -> ZenohConfig:
    """The :class:`ZenohConfig` of parsed :func:`add_zenoh_arguments` options over ``base``
    (e.g. the node's session in a deployment file).

    Endpoints given on the command line replace both of ``base``'s lists (``--listen`` alone
    leaves no ``connect``); ``--zenoh-config`` and ``--low-latency`` apply when given. Without
    endpoints ``base``'s are kept; with no ``base`` either, a node that ``listens`` (a base)
    listens on, and any other connects to, 127.0.0.1:7447.
    """
    listen, connect = list(args.listen or []), list(args.connect or [])
    if base is None:
        if not listen and not connect:
            (listen if listens else connect).append(loopback(DEFAULT_PORT))
        base = ZenohConfig()
    elif not listen and not connect:
        listen, connect = list(base.listen), list(base.connect)
    return msgspec.structs.replace(
        base,
        listen=listen,
        connect=connect,
        config_file=args.zenoh_config or base.config_file,
        low_latency=args.low_latency or base.low_latency,
    )


def session_for(
    sessions: Mapping[str, ZenohConfig], files: Mapping[str, str], node: str
) -> ZenohConfig:
    """The session of ``node`` in a deployment: its own entry of ``sessions``, else the
    ``default`` one, else loopback defaults; with its entry of ``files`` (its credentials
    under an ACL) as the Zenoh file instead of the session's ``config_file``."""
    session = sessions.get(node) or sessions.get("default") or ZenohConfig()
    file = files.get(node)
    return session if file is None else msgspec.structs.replace(session, config_file=file)
