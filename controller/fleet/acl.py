"""Zenoh access control for a fleet: only a member's controller may publish its transitions.

:func:`fleet_router_config` extends the deployment's router ACL (``config/zenoh/router-acl.json5``:
only controllers publish ``cmd_vel``, only bases receive it) with the fleet's keys
(:mod:`controller.fleet.keys`): the controller of robot ``R`` (user ``R-controller``) alone may
publish ``sspql/@v1/R/fleet/transitions`` and serve ``sspql/@v1/R/fleet/snapshot``; every
member's controller may receive all members' transitions and ask for their snapshots; a viewer
may watch; no sensor, base, viewer or other member may publish a transition under any key.
``config/zenoh/router-fleet.json5`` is this function's output for three robots.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from controller.fleet import keys

ROUTER_ACL = Path(__file__).resolve().parents[2] / "config" / "zenoh" / "router-acl.json5"
"""The single-robot router ACL the fleet's extends."""

ROLES = ("controller", "base")
"""The nodes of each fleet robot that get their own credentials (``<robot>-<role>``)."""


def user(robot: str, role: str) -> str:
    """The Zenoh user name of ``robot``'s ``role`` node."""
    return f"{robot}-{role}"


def access_control(members: Sequence[str], base: dict[str, Any]) -> dict[str, Any]:
    """``base``'s ``access_control`` (router-acl.json5's) with every robot's controller and
    base as its subjects and the fleet's rules added."""
    controllers = [user(r, "controller") for r in members]
    subjects = [s for s in base["subjects"] if s["id"] not in ("controller", "base")]
    subjects += [{"id": "controller", "usernames": controllers},
                 {"id": "base", "usernames": [user(r, "base") for r in members]}]
    rules = list(base["rules"]) + [
        {"id": "fleet-receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "declare_subscriber", "query", "reply", "declare_queryable"],
         "key_exprs": [keys.TRANSITIONS_ALL, keys.SNAPSHOT_ALL]},
        {"id": "fleet-listen", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "query"],
         "key_exprs": [keys.TRANSITIONS_ALL, keys.SNAPSHOT_ALL]},
    ]
    policies = list(base["policies"]) + [
        {"rules": ["fleet-receive", "fleet-listen"], "subjects": ["controller"]}]
    for robot in members:
        rule, subject = f"fleet-{robot}-publish", f"fleet-{robot}"
        rules.append({"id": rule, "permission": "allow", "flows": ["ingress"],
                      "messages": ["put", "declare_queryable", "reply"],
                      "key_exprs": [keys.transitions(robot), keys.snapshot(robot)]})
        subjects.append({"id": subject, "usernames": [user(robot, "controller")]})
        policies.append({"rules": [rule], "subjects": [subject]})
    return {**base, "rules": rules, "subjects": subjects, "policies": policies}


def fleet_router_config(members: Sequence[str], listen: str, dictionary_file: str,
                        password: str) -> zenoh.Config:
    """A router for the fleet ``members`` on ``listen`` that admits the users of
    ``dictionary_file`` (``user:password`` lines), itself user ``router`` with ``password``."""
    config = zenoh.Config.from_file(str(ROUTER_ACL))
    base = json.loads(config.get_json("access_control"))
    config.insert_json5("access_control", json.dumps(access_control(members, base)))
    config.insert_json5("listen/endpoints", json.dumps([listen]))
    config.insert_json5("transport/auth/usrpwd", json.dumps(
        {"user": "router", "password": password, "dictionary_file": dictionary_file}))
    return config


def write_credentials(directory: Path, members: Sequence[str],
                      extra: Sequence[str] = ("viewer",)) -> dict[str, Path]:
    """Fresh random passwords for every robot's roles and the ``extra`` users: the router's
    dictionary ``directory/credentials.txt`` and one client file per user
    (``directory/<user>.json5``), all mode 0600. Returns user -> client file (and
    ``"dictionary"`` -> the dictionary)."""
    directory.mkdir(parents=True, exist_ok=True)
    users = [user(r, role) for r in members for role in ROLES] + list(extra)
    passwords = {name: secrets.token_urlsafe(18) for name in users}
    files = {"dictionary": directory / "credentials.txt"}
    _private(files["dictionary"], "".join(f"{n}:{p}\n" for n, p in passwords.items()))
    for name, password in passwords.items():
        files[name] = directory / f"{name}.json5"
        _private(files[name], json.dumps(
            {"transport": {"auth": {"usrpwd": {"user": name, "password": password}}}}) + "\n")
    return files


def _private(path: Path, text: str) -> None:
    path.touch(mode=0o600, exist_ok=True)
    path.chmod(0o600)
    path.write_text(text)
