"""msgspec validation errors said the way a person editing a TOML file needs them.

msgspec reports ``Object contains unknown field `x` - at `$.zenoh[...].listen``: the path of
a dict entry is hidden behind ``[...]`` and an unknown key or a bad enum value comes without
the alternatives. :func:`explain` turns that into ``zenoh.controller.listen.x: unknown key
(expected one of: ...)``, finding the hidden dict key by validating each entry on its own and
listing the fields of the struct (or the values of the ``Literal``) the path leads to.
"""

from __future__ import annotations

import re
from typing import Any, Literal, get_args, get_origin, get_type_hints

import msgspec

_TOKEN = re.compile(r"\.([^.\[]+)|\[(\d+|\.\.\.)\]")


def explain(error: msgspec.ValidationError, data: object, root: type) -> str:
    """``"key.path: message"`` for an ``error`` raised converting ``data`` to ``root``."""
    message, sep, where = str(error).rpartition(" - at `")
    if not sep:
        message, where = str(error), "$`"
    names, kind = _walk(where.rstrip("`").removeprefix("$"), data, root)
    if message.startswith("Object contains unknown field `"):
        names.append(message.split("`")[1])
        struct = _struct_of(kind)
        fields = list(struct.__struct_fields__) if struct is not None else []
        message = "unknown key" + (f" (expected one of: {', '.join(fields)})" if fields else "")
    elif message.startswith("Invalid enum value"):
        options = _literal_of(kind)
        if options:
            message += f" (expected one of: {', '.join(repr(o) for o in options)})"
    path = ".".join(names).replace(".[", "[")
    return f"{path}: {message}" if path else message


def _walk(path: str, data: object, root: type) -> tuple[list[str], Any]:
    """The readable names along ``path`` and the type annotation it ends at."""
    names: list[str] = []
    kind: Any = root
    for field, index in _TOKEN.findall(path):
        if field:
            struct = _struct_of(kind)
            kind = get_type_hints(struct)[field] if struct is not None else Any
            data = data.get(field) if isinstance(data, dict) else None
            names.append(field)
        elif index == "...":
            kind, key = _dict_entry(kind, data)
            data = data.get(key) if isinstance(data, dict) and key is not None else None
            names.append(key if key is not None else "[...]")
        else:
            kind = _element_of(kind)
            data = data[int(index)] if isinstance(data, list) and int(index) < len(data) else None
            names.append(f"[{index}]")
    return names, kind


def _dict_entry(kind: Any, data: object) -> tuple[Any, str | None]:
    """The value type of a dict annotation and the key of its first entry that does not
    validate (None if that cannot be told)."""
    args = get_args(_unwrap(kind))
    value_type = args[1] if len(args) == 2 else Any
    if isinstance(data, dict):
        for key, value in data.items():
            try:
                msgspec.convert(value, value_type)
            except (msgspec.ValidationError, ValueError, TypeError):
                return value_type, str(key)
    return value_type, None


def _unwrap(kind: Any) -> Any:
    """``X`` of ``X | None``."""
    args = [a for a in get_args(kind) if a is not type(None)]
    return args[0] if get_origin(kind) is not dict and len(args) == 1 else kind


def _element_of(kind: Any) -> Any:
    args = get_args(_unwrap(kind))
    return args[0] if args else Any


def _struct_of(kind: Any) -> type[msgspec.Struct] | None:
    """The Struct type inside ``kind`` (through Optional, list, tuple, dict), or None."""
    if isinstance(kind, type) and issubclass(kind, msgspec.Struct):
        return kind
    for arg in get_args(kind):
        found = _struct_of(arg)
        if found is not None:
            return found
    return None


def _literal_of(kind: Any) -> tuple[object, ...]:
    """The values of a ``Literal`` annotation (through Optional), else ()."""
    kind = _unwrap(kind)
    return get_args(kind) if get_origin(kind) is Literal else ()
