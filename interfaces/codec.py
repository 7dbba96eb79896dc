"""Encoding and validation of messages on the wire (msgpack via msgspec).

Every sample a node receives goes through :func:`decode`. A malformed, oversized, wrong-type
or non-finite sample raises :class:`MessageError`, which the receiving node counts and logs
with its key and then drops: such a sample is never acted on.
"""

from __future__ import annotations

import functools
import itertools
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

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

    A valid message passes its type's :func:`_checker` (a few sums in C, a few microseconds
    for a whole :class:`~interfaces.messages.SimFrame`); only one failing it is walked value
    by value by :func:`_refuse`, which names the bad value or finds there is none.
    """
    if not _checker(type(message))(message):
        _refuse(type(message).__name__, message)
    _consistent(message)


def _consistent(message: Message) -> None:
    """Refuse inconsistent sonar arrays and geometry, in ``message`` or any message in it (e.g.
    the sonar scan of a :class:`~interfaces.messages.SimFrame`): the rules of
    :data:`_RULES`, applied where :func:`_ruled` found a ruled type."""
    for get, rule in _ruled(type(message)):
        try:
            part = get(message)
        except AttributeError:  # inside an optional message that is not there
            continue
        if part is not None:
            rule(part)


def _sonar_rule(scan: SonarScan) -> None:
    if not len(scan.ranges) == len(scan.ages) == len(scan.valid):
        raise MessageError("SonarScan ranges, ages and valid differ in length")


def _geometry_rule(geometry: SonarGeometry) -> None:
    if geometry.max_range <= geometry.min_range:
        raise MessageError("SonarGeometry max_range must exceed min_range")


_RULES: dict[type, Callable[[Any], None]] = {SonarScan: _sonar_rule, SonarGeometry: _geometry_rule}
"""Consistency rules beyond finiteness, by message type."""


_Ruled = tuple[tuple[Callable[[Message], Any], Callable[[Any], None]], ...]


@functools.cache
def _ruled(kind: type[Message]) -> _Ruled:
    """Where in a ``kind`` message a ruled type sits (a getter of it, possibly None) and its
    rule: ``kind`` itself, and its message fields at any depth (optional ones included)."""
    found: list[tuple[Callable[[Message], Any], Callable[[Any], None]]] = []

    def visit(part: type, path: str) -> None:
        if part in _RULES:
            found.append((operator.attrgetter(path) if path else _same, _RULES[part]))
        for field in msgspec.inspect.type_info(part).fields:  # type: ignore[attr-defined]
            nested = _message_type(field.type)
            if nested is not None:
                visit(nested, f"{path}.{field.name}" if path else field.name)

    visit(kind, "")
    return tuple(found)


def _same(message: Message) -> Message:
    return message


def _message_type(declared: msgspec.inspect.Type) -> type[Message] | None:
    """The message type of a field declared as a message or an optional one, else None."""
    if isinstance(declared, msgspec.inspect.UnionType):
        others = [t for t in declared.types if not isinstance(t, msgspec.inspect.NoneType)]
        declared = others[0] if len(others) == 1 else declared
    if isinstance(declared, msgspec.inspect.StructType) and issubclass(declared.cls, Message):
        return declared.cls
    return None


_NUMBER = (msgspec.inspect.FloatType, msgspec.inspect.IntType, msgspec.inspect.BoolType)
_TEXT = (msgspec.inspect.StrType, msgspec.inspect.LiteralType)


@dataclass(frozen=True, slots=True)
class _Layout:
    """The fields of one message type, and of the message fields it always has at any depth
    (dotted names, e.g. ``odom.x``), grouped by how :func:`_checker` checks them.

    ``numbers``: float, int and bool fields (their values summed at once); ``number_lists``:
    lists of numbers (each summed); ``message_lists``: lists of messages; ``optional``:
    optional message fields; ``others``: fields of any other type but text (e.g. optional
    numbers, maps), checked value by value.
    """

    numbers: tuple[str, ...] = ()
    number_lists: tuple[str, ...] = ()
    message_lists: tuple[tuple[str, type[Message]], ...] = ()
    optional: tuple[tuple[str, type[Message]], ...] = ()
    others: tuple[str, ...] = ()


def _layout(kind: type[Message]) -> _Layout:
    """The :class:`_Layout` of ``kind``, read from its declared field types."""
    groups: dict[str, list[Any]] = {name: [] for name in _Layout.__slots__}

    def visit(part: type, prefix: str) -> None:
        for field in msgspec.inspect.type_info(part).fields:  # type: ignore[attr-defined]
            declared, name = field.type, prefix + field.name
            if isinstance(declared, _NUMBER):
                groups["numbers"].append(name)
            elif isinstance(declared, msgspec.inspect.StructType):
                visit(declared.cls, f"{name}.")
            elif isinstance(declared, msgspec.inspect.ListType) and isinstance(
                declared.item_type, _NUMBER
            ):
                groups["number_lists"].append(name)
            elif isinstance(declared, msgspec.inspect.ListType) and isinstance(
                declared.item_type, msgspec.inspect.StructType
            ):
                groups["message_lists"].append((name, declared.item_type.cls))
            elif (nested := _message_type(declared)) is not None:
                groups["optional"].append((name, nested))
            elif not isinstance(declared, _TEXT):
                groups["others"].append(name)

    visit(kind, "")
    return _Layout(**{name: tuple(values) for name, values in groups.items()})


@functools.cache
def _checker(kind: type[Message]) -> Callable[[Message], bool]:
    """A function telling whether a ``kind`` message holds no non-finite number and no list
    longer than :data:`MAX_LIST_LEN`, at any depth, made once per type from its
    :func:`_layout`.

    A sum is NaN or infinite if any of its terms is, so one ``sum`` over one C-level getter
    of every number field (nested messages' too) checks them all, and one each list of
    numbers. False is not yet a verdict: a sum can overflow with every term finite (two
    1e308), and a message built in Python (to be encoded) is not type-checked, so a field may
    hold what its type does not say: :func:`_refuse` decides.
    """
    layout = _layout(kind)
    numbers = _tuple_getter(layout.numbers)
    lists = _tuple_getter(layout.number_lists)
    message_lists = tuple((operator.attrgetter(name), item) for name, item in layout.message_lists)
    optional = tuple((operator.attrgetter(name), part) for name, part in layout.optional)
    others = tuple(operator.attrgetter(name) for name in layout.others)
    isfinite, chain = math.isfinite, itertools.chain.from_iterable

    def plausible(message: Message) -> bool:
        try:
            if not isfinite(sum(numbers(message), 0.0)):
                return False
            if lists is not _none:
                items = lists(message)
                if max(map(len, items)) > MAX_LIST_LEN or not isfinite(sum(chain(items), 0.0)):
                    return False
            for get, item in message_lists:
                parts = get(message)
                if len(parts) > MAX_LIST_LEN or (parts and not all(map(_checker(item), parts))):
                    return False
            for get, part in optional:
                value = get(message)
                if value is not None and not _checker(part)(value):
                    return False
        except (TypeError, OverflowError, AttributeError):  # not what the type says, or an
            return False  # int beyond float range: walked by _refuse
        return not others or all(_plausible_value(get(message)) for get in others)

    return plausible


def _tuple_getter(names: tuple[str, ...]) -> Callable[[Message], tuple[Any, ...]]:
    """A C-level getter of ``names`` that always returns a tuple (``attrgetter`` of a single
    name returns the bare value)."""
    if len(names) > 1:
        return operator.attrgetter(*names)
    if names:
        single = operator.attrgetter(names[0])
        return lambda message: (single(message),)
    return _none


def _none(_message: Message) -> tuple[Any, ...]:
    """The getter of no field."""
    return ()


def _plausible_value(value: object) -> bool:
    """:func:`_checker`'s verdict for a value of any type, one item at a time (what is neither a
    number, a list nor a message holds no float to check)."""
    if isinstance(value, Message):
        return _checker(type(value))(value)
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
