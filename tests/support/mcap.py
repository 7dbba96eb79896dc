"""Reading an exported ``.mcap`` back with a reader we did not write (rosbags)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader


def read_mcap(path: Path) -> tuple[dict[str, str], dict[str, list[tuple[int, Any]]],
                                   dict[str, list[bytes]]]:
    """Every topic's type, messages (log time ns, deserialised) and raw data, by rosbags."""
    types: dict[str, str] = {}
    messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    raw: dict[str, list[bytes]] = defaultdict(list)
    with AnyReader([path]) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, timestamp, data in reader.messages():
            messages[connection.topic].append(
                (timestamp, reader.deserialize(data, connection.msgtype)))
            raw[connection.topic].append(bytes(data))
    return types, dict(messages), dict(raw)
