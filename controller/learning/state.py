"""An agent's complete state, its one-file encoding, and the atomic write.

Format: a NumPy ``.npz`` archive (no pickles) holding the agent's arrays plus ``header``, the
UTF-8 JSON of ``{"format": "sspql-agent", "version": 1, "learner": ..., ...}``. Reading checks
the format name and version before anything else, so a foreign, truncated or corrupt file is a
``ValueError`` saying so, never a half-restored agent. Writing goes to a temporary file in the
same directory, is fsynced, then renamed over the target: a crash leaves the old file or the
new one, never a mix.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "sspql-agent"
VERSION = 1
_HEADER = "header"


@dataclass(frozen=True)
class AgentState:
    """JSON-serialisable ``meta`` (learner name, sizes, config, counters, RNG) and arrays."""

    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]

    def array(self, name: str, dtype: type[np.generic], shape: tuple[int, ...]) -> np.ndarray:
        """The array ``name``, checked for dtype and shape (ValueError naming what is wrong)."""
        if name not in self.arrays:
            raise ValueError(f"agent state lacks the array {name!r}")
        array = self.arrays[name]
        if array.dtype != dtype or array.shape != shape:
            raise ValueError(f"agent state array {name!r} is {array.dtype}{list(array.shape)}, "
                             f"expected {np.dtype(dtype)}{list(shape)}")
        return array

    def vector(self, name: str, dtype: type[np.generic]) -> np.ndarray:
        """The 1-D array ``name`` of any length, checked for dtype."""
        array = self.arrays.get(name)
        return self.array(name, dtype, (array.shape[0] if array is not None and array.ndim == 1
                                        else -1,))


def encode_state(state: AgentState) -> bytes:
    """The state as the bytes of one ``.npz`` file."""
    if _HEADER in state.arrays:
        raise ValueError(f"array name {_HEADER!r} is reserved")
    header = json.dumps({"format": FORMAT, "version": VERSION, **state.meta}).encode()
    contents = {_HEADER: np.frombuffer(header, dtype=np.uint8), **state.arrays}
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **contents)
    return buffer.getvalue()


def decode_state(data: bytes) -> AgentState:
    """Parse bytes written by :func:`encode_state`; ValueError if they are anything else."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            if _HEADER not in archive.files:
                raise ValueError("no header")
            arrays = {name: archive[name] for name in archive.files}
        meta = json.loads(arrays.pop(_HEADER).tobytes().decode())
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile,
            UnicodeDecodeError) as error:
        raise ValueError(f"not a readable {FORMAT} file: {error}") from error
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"not an {FORMAT} file (its header names another format)")
    if meta.get("version") != VERSION:
        raise ValueError(f"{FORMAT} version {meta.get('version')!r} is not supported "
                         f"(this code reads version {VERSION})")
    del meta["format"], meta["version"]
    return AgentState(meta=meta, arrays=arrays)


def write_atomic(path: str | Path, data: bytes) -> None:
    """Replace ``path`` with ``data``: temp file in the same directory, fsync, rename."""
    target = Path(path)
    descriptor, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.",
                                             suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)
