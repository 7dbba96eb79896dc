"""Encoding and validation of messages on the wire (msgpack via msgspec).

Every sample a node receives goes through :func:`decode`. A malformed, oversized, wrong-type
or non-finite sample raises :class:`MessageError`, which the receiving node counts and logs
with its key and then drops: such a sample is never acted on.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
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
    """Refuse non-finite numbers, over-long lists and inconsistent sonar arrays.

    A valid message passes :func:`_plausible` (a few sums in C, microseconds for a sonar
    scan); only one failing it is walked value by value by :func:`_refuse`, which names the
    bad value or finds there is none.
    """
    if not _plausible(message):
        _refuse(type(message).__name__, message)
    _consistent(message)


def _consistent(message: Message) -> None:
    """Refuse inconsistent sonar arrays and geometry, in ``message`` or any message field of
    it (e.g. the sonar scan of a :class:`~interfaces.messages.SimFrame`)."""
    if isinstance(message, SonarScan) and not (
        len(message.ranges) == len(message.ages) == len(message.valid)
    ):
        raise MessageError("SonarScan ranges, ages and valid differ in length")
    if isinstance(message, SonarGeometry) and message.max_range <= message.min_range:
        raise MessageError("SonarGeometry max_range must exceed min_range")
    for name in _layout(type(message)).messages:
        _consistent(getattr(message, name))


@dataclass(frozen=True, slots=True)
class _Layout:
    """The fields of one message type, grouped by how :func:`_plausible` checks them.

    ``numbers`` gets the values of the float, int and bool fields as a tuple (summed);
    ``number_lists`` names lists of numbers (summed), ``message_lists`` lists of messages and
    ``messages`` nested messages (recursed into); ``others`` fields of any other type but text
    (e.g. optional numbers, maps), checked value by value.
    """

    numbers: Callable[[Message], tuple[float, ...]]
    number_lists: tuple[str, ...]
    message_lists: tuple[str, ...]
    messages: tuple[str, ...]
    others: tuple[str, ...]


_NUMBER = (msgspec.inspect.FloatType, msgspec.inspect.IntType, msgspec.inspect.BoolType)
_TEXT = (msgspec.inspect.StrType, msgspec.inspect.LiteralType)


@functools.cache
def _layout(kind: type[Message]) -> _Layout:
    """The :class:`_Layout` of ``kind``, read once from its declared field types."""
    groups: dict[str, list[str]] = {
        group: [] for group in ("numbers", "number_lists", "message_lists", "messages", "others")
    }
    for field in msgspec.inspect.type_info(kind).fields:  # type: ignore[attr-defined]
        group = _group(field.type)
        if group:
            groups[group].append(field.name)
    return _Layout(
        numbers=_tuple_getter(groups.pop("numbers")),
        **{group: tuple(names) for group, names in groups.items()},
    )


def _group(declared: msgspec.inspect.Type) -> str:
    """The :class:`_Layout` group of a field of type ``declared``; '' for text."""
    if isinstance(declared, _NUMBER):
        return "numbers"
    if isinstance(declared, msgspec.inspect.StructType):
        return "messages"
    if isinstance(declared, msgspec.inspect.ListType):
        if isinstance(declared.item_type, _NUMBER):
            return "number_lists"
        if isinstance(declared.item_type, msgspec.inspect.StructType):
            return "message_lists"
    return "" if isinstance(declared, _TEXT) else "others"


def _tuple_getter(names: list[str]) -> Callable[[Message], tuple[float, ...]]:
    """A C-level getter of ``names`` that always returns a tuple (``attrgetter`` of a single
    name returns the bare value)."""
    if len(names) > 1:
        return operator.attrgetter(*names)
    if names:
        single = operator.attrgetter(names[0])
        return lambda message: (single(message),)
    return lambda _message: ()


def _plausible(message: Message) -> bool:
    """True if ``message`` holds no non-finite number and no list longer than
    :data:`MAX_LIST_LEN`, at any depth.

    A sum is NaN or infinite if any of its terms is, so one ``sum`` checks all the number
    fields and one each list of numbers. False is not yet a verdict: a sum can overflow with
    every term finite (two 1e308), and a message built in Python (to be encoded) is not
    type-checked, so a field may hold what its type does not say: :func:`_refuse` decides.
    """
    layout = _layout(type(message))
    try:
        if not math.isfinite(sum(layout.numbers(message), 0.0)):
            return False
        for name in layout.number_lists:
            items = getattr(message, name)
            if len(items) > MAX_LIST_LEN or not math.isfinite(sum(items, 0.0)):
                return False
    except (TypeError, OverflowError):  # not numbers after all, or an int beyond float range
        return False
    for name in layout.message_lists:
        items = getattr(message, name)
        if len(items) > MAX_LIST_LEN or not all(map(_plausible_value, items)):
            return False
    return all(_plausible_value(getattr(message, name)) for name in layout.messages) and all(
        _plausible_value(getattr(message, name)) for name in layout.others
    )


def _plausible_value(value: object) -> bool:
    """:func:`_plausible` for a value of any type, one item at a time (what is neither a
    number, a list nor a message holds no float to check)."""
    if isinstance(value, Message):
        return _plausible(value)
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return len(value) <= MAX_LIST_LEN and all(map(_plausible_value, value))
    return True


def _refuse(path: str, value: object) -> None:
    """Raise :class:`MessageError` naming the first non-finite float or over-long list in
    ``value`` (found at ``path``); return if there is none."""
    if isinstance(value, float) and not math.isfinite(value):
        raise MessageError(f"{path} is not finite ({value})")
    if isinstance(value, list):
        if len(value) > MAX_LIST_LEN:
            raise MessageError(f"{path} has {len(value)} items, more than {MAX_LIST_LEN}")
        for index, item in enumerate(value):
            _refuse(f"{path}[{index}]", item)
    if isinstance(value, Message):
        for field in value.__struct_fields__:
            _refuse(f"{path}.{field}", getattr(value, field))
