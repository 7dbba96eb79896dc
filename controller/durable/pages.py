"""Rows read straight from an SQLite file's pages, for a journal SQLite can no longer read.

When the b-tree of a journal is damaged (a truncated file, random bytes over an interior
page, a broken header) SQLite stops at the first bad page, though most rows still sit intact
in their leaf pages. :func:`scan` walks every page of the file and of its write-ahead log
(committed frames of the current log only) and decodes every cell of every table-leaf page;
:mod:`controller.durable.repair` keeps those that are journal rows whose checksum verifies
(:func:`controller.durable.journal.verifies`), so nothing damaged is ever taken for a row.

Only the parts of the SQLite file format (https://www.sqlite.org/fileformat.html) that a
journal uses are read: table-leaf pages, records without overflow (a journal row is a few
hundred bytes), the WAL's header and frame headers.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

DEFAULT_PAGE_SIZE = 4096
"""Assumed when the file header is unreadable (SQLite's default, which the journal uses)."""

_MAGIC = b"SQLite format 3\x00"
_WAL_MAGIC = (0x377F0682, 0x377F0683)
_TABLE_LEAF = 0x0D
_TABLE_INTERIOR = 0x05

Cell = tuple[int, list[object]]
"""A table-leaf cell: its rowid and the record's values (None, int, float, str or bytes)."""


def _varint(data: bytes, at: int) -> tuple[int, int]:
    """SQLite's big-endian varint at ``at``: (value, offset after it)."""
    value = 0
    for i in range(8):
        byte = data[at + i]
        value = (value << 7) | (byte & 0x7F)
        if byte < 0x80:
            return value, at + i + 1
    return (value << 8) | data[at + 8], at + 9


def _value(kind: int, data: bytes, at: int) -> tuple[object, int]:
    """The value of serial type ``kind`` at ``at``: (value, offset after it)."""
    if kind == 0:
        return None, at
    if kind in (8, 9):
        return kind - 8, at
    if 1 <= kind <= 6:
        size = (1, 2, 3, 4, 6, 8)[kind - 1]
        return int.from_bytes(data[at : at + size], "big", signed=True), at + size
    if kind == 7:
        return struct.unpack(">d", data[at : at + 8])[0], at + 8
    if kind >= 12:
        size = (kind - 12) // 2
        raw = data[at : at + size]
        if len(raw) != size:
            raise ValueError("record runs past its cell")
        return (raw.decode() if kind % 2 else raw), at + size
    raise ValueError(f"reserved serial type {kind}")


def _record(payload: bytes) -> list[object]:
    header_size, at = _varint(payload, 0)
    kinds = []
    while at < header_size:
        kind, at = _varint(payload, at)
        kinds.append(kind)
    values, at = [], header_size
    for kind in kinds:
        value, at = _value(kind, payload, at)
        values.append(value)
    if at != len(payload):
        raise ValueError("record size disagrees with its cell")
    return values


def leaf_cells(page: bytes, *, first: bool, usable: int) -> Iterator[Cell]:
    """The cells of ``page`` if it is a table leaf (none otherwise); a cell that does not
    decode is skipped. ``first``: page 1, whose b-tree header follows the 100-byte file
    header; ``usable``: page size less the reserved bytes."""
    header = 100 if first else 0
    if len(page) < header + 8 or page[header] != _TABLE_LEAF:
        return
    count = int.from_bytes(page[header + 3 : header + 5], "big")
    max_local = usable - 35
    for i in range(count):
        pointer_at = header + 8 + 2 * i
        try:
            at = int.from_bytes(page[pointer_at : pointer_at + 2], "big")
            size, at = _varint(page, at)
            rowid, at = _varint(page, at)
            if size > max_local or at + size > usable:
                continue  # an overflowing or out-of-page cell: not a journal row
            yield rowid, _record(page[at : at + size])
        except (IndexError, ValueError, UnicodeDecodeError, struct.error):
            continue


def _page_size(header: bytes) -> tuple[int, int]:
    """(page size, usable size) from a database header, the defaults when it is damaged."""
    if header.startswith(_MAGIC) and len(header) >= 21:
        size = int.from_bytes(header[16:18], "big")
        size = 65536 if size == 1 else size
        if size >= 512 and size & (size - 1) == 0:
            return size, size - header[20]
    return DEFAULT_PAGE_SIZE, DEFAULT_PAGE_SIZE


def header_pages(path: Path) -> tuple[int, int] | None:
    """(pages the file has, pages its header says it has) when the header is intact and
    records its size, else None: a file with fewer pages than its header says was cut."""
    try:
        with path.open("rb") as file:
            header = file.read(100)
        size = path.stat().st_size
    except OSError:
        return None
    if not header.startswith(_MAGIC) or len(header) < 100 or header[24:28] != header[92:96]:
        return None  # the size field is only valid while the two change counters agree
    page_size, _ = _page_size(header)
    return -(-size // page_size), int.from_bytes(header[28:32], "big")


def _dividers(page: bytes, *, first: bool) -> list[int]:
    """The rowid keys of a table-interior page, in page order (empty if it is not one)."""
    header = 100 if first else 0
    if len(page) < header + 12 or page[header] != _TABLE_INTERIOR:
        return []
    count = int.from_bytes(page[header + 3 : header + 5], "big")
    keys = []
    for i in range(count):
        pointer_at = header + 12 + 2 * i
        try:
            at = int.from_bytes(page[pointer_at : pointer_at + 2], "big")
            keys.append(_varint(page, at + 4)[0])
        except IndexError:
            return []
    return keys


def highest_divider(path: Path) -> int:
    """The largest rowid key on any intact-looking table-interior page of the file (keys
    strictly increasing): a lower bound of the largest rowid the table held, readable when
    the leaves at its end are gone (0 when there is none)."""
    try:
        data = path.read_bytes()
    except OSError:
        return 0
    page_size, _ = _page_size(data[:100])
    best = 0
    for start in range(0, len(data), page_size):
        keys = _dividers(data[start : start + page_size], first=start == 0)
        if keys and all(a < b for a, b in zip(keys, keys[1:], strict=False)) and keys[-1] < 1 << 48:
            best = max(best, keys[-1])
    return best


def _wal_pages(path: Path, page_size: int) -> Iterator[tuple[int, bytes]]:
    """(page number, page) of the committed frames of a WAL file, newest first."""
    try:
        data = path.read_bytes()
    except OSError:
        return
    if len(data) < 32 or int.from_bytes(data[:4], "big") not in _WAL_MAGIC:
        return
    size = int.from_bytes(data[8:12], "big") or page_size
    salts = data[16:24]
    frames, committed = [], 0
    at = 32
    while at + 24 + size <= len(data):
        if data[at + 8 : at + 16] != salts:
            break  # a frame of an earlier log generation: the current log ends here
        frames.append((int.from_bytes(data[at : at + 4], "big"), data[at + 24 : at + 24 + size]))
        if int.from_bytes(data[at + 4 : at + 8], "big"):
            committed = len(frames)
        at += 24 + size
    yield from reversed(frames[:committed])


def scan(path: Path, *, wal_only: bool = False) -> Iterator[Cell]:
    """Every decodable table-leaf cell of the database at ``path`` and its ``-wal``: the
    log's committed pages first (newest first, the most recent version of a page; frame
    checksums are not checked, so a damaged frame does not hide the frames after it), then
    the file's unless ``wal_only``. The same row may come more than once (a page in both, or
    in several frames); callers deduplicate."""
    try:
        with path.open("rb") as file:
            data = file.read() if not wal_only else file.read(100)
    except OSError:
        data = b""
    page_size, usable = _page_size(data[:100])
    wal = path.with_name(path.name + "-wal")
    for number, page in _wal_pages(wal, page_size):
        yield from leaf_cells(page, first=number == 1, usable=usable)
    if wal_only:
        return
    for start in range(0, len(data), page_size):  # a truncated last page too
        yield from leaf_cells(data[start : start + page_size], first=start == 0, usable=usable)
