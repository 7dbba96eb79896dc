"""Encoding and validation of messages on the wire (msgpack via msgspec).

Every sample a node receives goes through :func:`decode`. A malformed, oversized, wrong-type
or non-finite sample raises :class:`MessageError`, which the receiving node counts and logs
with its key and then drops: such a sample is never acted on.
"""

from __future__ import annotations

import math
from typing import TypeVar

import msgspec

from interfaces.messages import Message, SonarGeometry, SonarScan

MAX_PAYLOAD_BYTES = 64 * 1024
"""Largest sample any node accepts; the biggest real message is well under 2 KiB."""

MAX_LIST_LEN = 256
"""Longest list field accepted (16 sonars, a handful of blobs)."""

M = TypeVar("M", bound=Message)

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[type, msgspec.msgpack.Decoder] = {}


class MessageError(ValueError):
    """A received sample that must not be acted on; the text says what was wrong."""


def encode(message: Message) -> bytes:
    """Serialise a message to msgpack bytes (the payload of a Zenoh sample)."""
    _check(message)
    return _encoder.encode(message)


def decode(payload: bytes | bytearray | memoryview, kind: type[M]) -> M:
    """Parse and validate ``payload`` as a ``kind`` message, or raise :class:`MessageError`."""
    size = len(payload)
    if size > MAX_PAYLOAD_BYTES:
        raise MessageError(f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}")
    decoder = _decoders.get(kind)
    if decoder is None:
        decoder = _decoders[kind] = msgspec.msgpack.Decoder(kind)
    try:
        message = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as error:
        raise MessageError(f"not a valid {kind.__name__}: {error}") from error
    _check(message)
    return message


def _check(message: Message) -> None:
    """Refuse non-finite numbers, over-long lists and inconsistent sonar arrays."""
    for field in message.__struct_fields__:
        _check_value(f"{type(message).__name__}.{field}", getattr(message, field))
    if isinstance(message, SonarScan) and not (
        len(message.ranges) == len(message.ages) == len(message.valid)
    ):
        raise MessageError("SonarScan ranges, ages and valid differ in length")
    if isinstance(message, SonarGeometry) and message.max_range <= message.min_range:
        raise MessageError("SonarGeometry max_range must exceed min_range")


def _check_value(path: str, value: object) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise MessageError(f"{path} is not finite ({value})")
    if isinstance(value, list):
        if len(value) > MAX_LIST_LEN:
            raise MessageError(f"{path} has {len(value)} items, more than {MAX_LIST_LEN}")
        for index, item in enumerate(value):
            _check_value(f"{path}[{index}]", item)
    if isinstance(value, Message):
        for field in value.__struct_fields__:
            _check_value(f"{path}.{field}", getattr(value, field))
