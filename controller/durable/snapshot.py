"""Atomic, checksummed snapshots of the learner: arrays plus a JSON header in one file.

A snapshot is written with the learners' own atomic write (temporary file, fsync, rename,
directory fsync: :func:`controller.learning.state.write_atomic`), so a crash leaves either
the old set of snapshots or the new one, never a half-written file under a snapshot name.
Each file holds a SHA-256 of its payload: a snapshot damaged later (a truncated copy, a bad
sector) is detected on load, logged as a warning, and the previous one is used instead. The
newest ``keep`` snapshots are kept.

File layout: ``MAGIC`` (8 bytes) | SHA-256 of the payload (32) | payload length (8, little
endian) | payload, where the payload is a NumPy ``.npz`` archive (no pickles) whose
``__meta__`` entry is the UTF-8 JSON header (sequence number, counters, RNG state, ...).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.learning.state import write_atomic

MAGIC = b"SSPQLSN1"
_HEADER = len(MAGIC) + 32 + 8
_META = "__meta__"
_NAME = re.compile(r"snapshot-(\d{12})\.snap")

log = logging.getLogger(__name__)


def is_snapshot_name(name: str) -> bool:
    """True for a snapshot file's name (``snapshot-<12-digit seq>.snap``)."""
    return _NAME.fullmatch(name) is not None


class SnapshotError(ValueError):
    """A snapshot file that is not a complete, intact snapshot; the text says why."""


@dataclass(frozen=True, slots=True)
class Snapshot:
    """A loaded snapshot: the journal sequence number it covers, its header and arrays."""

    seq: int
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]
    path: Path


def encode(meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of a snapshot file holding ``meta`` (JSON-serialisable) and ``arrays``."""
    if _META in arrays:
        raise ValueError(f"array name {_META!r} is reserved for the header")
    buffer = io.BytesIO()
    entries: dict[str, Any] = {k: np.asarray(v) for k, v in arrays.items()}
    entries[_META] = np.frombuffer(json.dumps(dict(meta), sort_keys=True).encode(), np.uint8)
    np.savez(buffer, **entries)
    payload = buffer.getvalue()
    return MAGIC + hashlib.sha256(payload).digest() + len(payload).to_bytes(8, "little") + payload


def decode(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Check and parse a snapshot file's bytes, or raise :class:`SnapshotError`."""
    if len(data) < _HEADER or not data.startswith(MAGIC):
        raise SnapshotError("not a snapshot file (bad magic or shorter than its header)")
    digest = data[len(MAGIC) : len(MAGIC) + 32]
    length = int.from_bytes(data[len(MAGIC) + 32 : _HEADER], "little")
    payload = data[_HEADER:]
    if len(payload) != length:
        raise SnapshotError(f"truncated: payload of {len(payload)} bytes, header says {length}")
    if hashlib.sha256(payload).digest() != digest:
        raise SnapshotError("checksum mismatch")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        meta = json.loads(arrays.pop(_META).tobytes())
    except (ValueError, KeyError, OSError, zipfile.BadZipFile) as error:  # not our archive
        raise SnapshotError(f"unreadable payload: {error}") from error
    if not isinstance(meta, dict) or not isinstance(meta.get("seq"), int):
        raise SnapshotError("header lacks an integer 'seq'")
    return meta, arrays


class SnapshotStore:
    """The snapshot files of one learner directory, newest first."""

    def __init__(self, directory: Path | str, *, keep: int = 2) -> None:
        """``keep`` >= 2 so a damaged newest snapshot always has a predecessor."""
        if keep < 2:
            raise ValueError(f"keep must be >= 2 (a previous snapshot to fall back on), got {keep}")
        self.directory = Path(directory)
        self.keep = keep

    def paths(self) -> list[Path]:
        """Snapshot files, newest (highest sequence number) first."""
        if not self.directory.is_dir():
            return []
        found = [p for p in self.directory.iterdir() if is_snapshot_name(p.name)]
        return sorted(found, key=lambda p: p.name, reverse=True)

    def write(self, seq: int, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Path:
        """Atomically write the snapshot covering journal rows up to ``seq``; prune old ones."""
        if seq < 0:
            raise ValueError(f"seq must be >= 0, got {seq}")
        final = self.directory / f"snapshot-{seq:012d}.snap"
        write_atomic(final, encode({**meta, "seq": seq}, arrays))
        for old in self.paths()[self.keep :]:
            old.unlink()
        return final

    def load_latest(self) -> Snapshot | None:
        """The newest intact snapshot (None if there is none); damaged ones are skipped with a
        warning naming the file and the damage."""
        for path in self.paths():
            try:
                meta, arrays = decode(path.read_bytes())
            except (SnapshotError, OSError) as error:
                log.warning("snapshot %s is damaged (%s): falling back to the previous one",
                            path, error)
                continue
            return Snapshot(int(meta["seq"]), meta, arrays, path)
        return None

    def remove_temporaries(self) -> None:
        """Delete half-written temporary files a kill during :meth:`write` left behind."""
        if self.directory.is_dir():
            for path in self.directory.glob(".snapshot-*.tmp"):
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
