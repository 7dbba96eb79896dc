"""What a deployment needs besides a valid file: the files it names, and its devices.

``sspql config check`` runs these after decoding a deployment file (:mod:`sspql.config`):

- every Zenoh file a node uses exists and is a valid Zenoh configuration; the credentials in
  it (``transport/auth/usrpwd``: a node's own password, a router's ``dictionary_file`` of
  ``user:password`` lines) exist, parse and are not the shipped examples (``CHANGE-ME...``),
  since access control is only as good as its passwords; every TLS file it names (CA,
  certificate, private key) exists and parses as PEM, and each certificate matches its key;
- the CAN base's DBC (the deployment's, or the one shipped in :mod:`drivers`) loads and has
  every message the driver uses;
- with ``--devices`` (on the robot): which configured devices are absent right now, one line
  each (:meth:`~drivers.can_base.CanBaseConfig.hardware` and its siblings say what each
  driver opens).

Each check raises ``ValueError`` with a one-line message naming the file; the caller adds
the deployment file's path.
"""

from __future__ import annotations

import json
import re
import ssl
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from drivers.runner import Device
from interfaces.session import endpoint_host

EXAMPLE_PASSWORD = "CHANGE-ME"
"""The prefix of every password in the shipped examples (``config/zenoh/``)."""

TLS_PAIRS = (("connect_certificate", "connect_private_key"),
             ("listen_certificate", "listen_private_key"))
"""The certificate and key settings of ``transport/link/tls``, each certificate with its key."""


def check_zenoh_file(file: Path) -> None:
    """``file`` exists, is a Zenoh configuration, and its credentials and TLS files are usable."""
    import zenoh

    if not file.is_file():
        raise ValueError(f"no such file {file}")
    try:
        config = zenoh.Config.from_file(str(file))
    except Exception as error:  # zenoh raises its own ZError for any bad key or value
        raise ValueError(f"{file}: {zenoh_error(str(error))}") from None
    defaults = zenoh.Config()
    for key in ("listen/endpoints", "connect/endpoints"):
        if config.get_json(key) == defaults.get_json(key):
            continue  # the file does not set them (Zenoh's own defaults include port 0)
        for endpoint in _endpoints(json.loads(config.get_json(key))):
            try:
                endpoint_host(endpoint)
            except ValueError as error:
                raise ValueError(f"{file}: {key.replace('/', '.')}: {error}") from None
    _check_credentials(file, _setting(config, "transport/auth/usrpwd"))
    _check_tls(file, _setting(config, "transport/link/tls"))


_LOCATION = re.compile(r"line: (\d+), column: (\d+)|^\s*--> (\d+):(\d+)", re.MULTILINE)


def zenoh_error(text: str) -> str:
    """Zenoh's (Rust) error text in one line: ``line L, column C: what`` when it has a
    location, without the Rust source location it ends with."""
    text = re.sub(r" at \S+\.rs:\d+\.?$", "", text.strip())
    message = re.search(r'msg: "(.*?)", location:', text) or re.search(r"^\s*= (.*)$", text,
                                                                        re.MULTILINE)
    what = message.group(1) if message else "; ".join(
        line.strip() for line in text.splitlines() if line.strip())
    location = _LOCATION.search(text)
    if location is None:
        return what
    line, column = (group for group in location.groups() if group is not None)
    return f"line {line}, column {column}: {what}"


def _endpoints(value: Any) -> list[str]:
    """A Zenoh file's endpoints: a list, or lists per mode (``{router: [...], peer: [...]}``)."""
    if isinstance(value, list):
        return [str(endpoint) for endpoint in value]
    if isinstance(value, dict):
        return [str(endpoint) for part in value.values() for endpoint in _endpoints(part)]
    return []


def _setting(config: Any, key: str) -> dict[str, Any]:
    """The table ``key`` of a ``zenoh.Config`` (empty when absent)."""
    value = json.loads(config.get_json(key))
    return value if isinstance(value, dict) else {}


def _check_credentials(file: Path, usrpwd: dict[str, Any]) -> None:
    """A node's own password and a router's dictionary of them: present, never the example."""
    user, password = usrpwd.get("user"), usrpwd.get("password")
    if (user is None) != (password is None):
        raise ValueError(f"{file}: transport.auth.usrpwd needs both user and password")
    if password is not None:
        _refuse_example(f"{file}: the password of user {user!r}", str(password))
    dictionary = usrpwd.get("dictionary_file")
    if dictionary is None:
        return
    path = Path(dictionary)
    try:
        lines = path.read_text().splitlines()
    except OSError as error:
        raise ValueError(f"{file}: credentials file {path}: {error.strerror}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{file}: credentials file {path}: not text") from None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        name, sep, secret = line.partition(":")
        if not (sep and name and secret):
            raise ValueError(f"{path}:{number}: not a user:password line")
        _refuse_example(f"{path}:{number}: the password of user {name!r}", secret)


def _refuse_example(what: str, password: str) -> None:
    if password.startswith(EXAMPLE_PASSWORD):
        raise ValueError(f"{what} is the shipped example {password!r}: set a real one "
                         "(the same in the node's file and the router's credentials file)")


def _check_tls(file: Path, tls: dict[str, Any]) -> None:
    """Every TLS file named exists and parses; each certificate goes with its private key."""
    named = {key: value for key, value in tls.items()
             if key.endswith(("_certificate", "_private_key")) and isinstance(value, str)}
    for key, path in named.items():
        if not Path(path).is_file():
            raise ValueError(f"{file}: transport.link.tls.{key}: no such file {path}")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    if "root_ca_certificate" in named:
        ca = named["root_ca_certificate"]
        _load_pem(file, f"root_ca_certificate {ca}", context.load_verify_locations, ca)
    for certificate, key in TLS_PAIRS:
        if (certificate in named) != (key in named):
            raise ValueError(f"{file}: transport.link.tls.{certificate} and {key} go together")
        if certificate in named:
            _load_pem(file, f"{certificate} {named[certificate]} with {key} {named[key]}",
                      context.load_cert_chain, named[certificate], named[key])


def _load_pem(file: Path, what: str, load: Callable[..., None], *paths: str) -> None:
    try:
        load(*paths)
    except ssl.SSLError as error:
        raise ValueError(f"{file}: transport.link.tls.{what}: not PEM, or the certificate "
                         f"and key do not match ({error.reason or error})") from None


def check_dbc(dbc: str) -> None:
    """The CAN base's DBC (empty: the one shipped in :mod:`drivers`) loads with every message
    the driver uses."""
    from drivers.odrive import DEFAULT_DBC, CanSimpleCodec

    CanSimpleCodec(dbc or DEFAULT_DBC)


def absent(devices: Iterable[tuple[str, Device]]) -> list[str]:
    """One line per device that is not there now, ``key: what is absent``; ``devices`` are
    (key path in the deployment file, device)."""
    lines = []
    for key, device in devices:
        if device.present():
            continue
        where = "" if device.path in device.what else f" (no {device.path})"
        if Path(device.path).is_symlink():
            where = f" ({device.path} is a link to nothing)"
        lines.append(f"{key}: {device.what} is absent{where}")
    return lines
