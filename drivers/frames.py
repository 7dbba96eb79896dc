"""Where camera frames come from: a V4L2 device (or video file) through OpenCV, or a frame file.

The camera driver reads BGR frames from a :class:`FrameSource`:
- :class:`OpenCvSource` (``source = "opencv"``): ``cv2.VideoCapture`` on ``/dev/video0``, a
  device index or a video file; failed reads are counted as drops and the device is reopened
  with back-off, a ``/dev/v4l/by-id/...`` link followed afresh each time
  (:func:`drivers.devices.device_node`).
- :class:`FrameFileSource` (``source = "file"``): the newest frame in a file that a producer
  replaces atomically (write a temporary file, ``os.replace``). This is how the HIL emulator
  hands rendered frames across processes: nothing but a path on a local (tmpfs) directory, no
  socket, and a reader can never see half a frame. Each frame carries a sequence number, so
  frames the reader missed are counted as drops.

The file holds a 32-byte header (magic ``SSPQLFR1``, u64 sequence, f64 stamp in s,
u32 height, u32 width, little-endian) followed by ``height * width * 3`` bytes of BGR.
:class:`FrameFileWriter` writes it.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt

from drivers.devices import device_node

log = logging.getLogger(__name__)

Image = npt.NDArray[np.uint8]

_HEADER = struct.Struct("<8sQdII")
_MAGIC = b"SSPQLFR1"
MAX_FRAME_PIXELS = 4096 * 4096


@dataclass(frozen=True, slots=True)
class Frame:
    """One frame: BGR pixels, when it was taken (s) and the source's sequence number."""

    image: Image
    stamp: float
    seq: int


class FrameSource(Protocol):
    """Anything the camera driver can take frames from."""

    dropped: int
    """Frames lost before they reached the driver (failed reads, sequence gaps)."""

    def read(self, timeout: float) -> Frame | None:
        """The next frame within ``timeout`` s, or None."""

    def close(self) -> None:
        """Release the device or file."""


class OpenCvSource:
    """Frames from ``cv2.VideoCapture``: a V4L2 device path or index, or a video file."""

    def __init__(
        self,
        device: str,
        *,
        width: int = 640,
        height: int = 480,
        fps: float = 10.0,
        reopen_after: int = 10,
        backoff_max: float = 2.0,
    ) -> None:
        self.device = device
        self.size = (width, height)
        self.fps = fps
        self.reopen_after = reopen_after
        self.backoff_max = backoff_max
        self.dropped = 0
        self.reopens = 0
        self._capture: cv2.VideoCapture | None = None
        self._failures = 0
        self._backoff = 0.1
        self._next_open = 0.0
        self._seq = 0

    def read(self, timeout: float) -> Frame | None:
        """Grab one frame (VideoCapture blocks for at most a frame period)."""
        capture = self._open()
        if capture is None:
            time.sleep(timeout)
            return None
        ok, image = capture.read()
        if not ok or image is None:
            self.dropped += 1
            self._failures += 1
            if self._failures >= self.reopen_after:
                log.warning("camera %s: %d failed reads, reopening", self.device, self._failures)
                self.close()
            return None
        self._failures = 0
        self._seq += 1
        return Frame(image=np.asarray(image, dtype=np.uint8), stamp=time.monotonic(), seq=self._seq)

    def close(self) -> None:
        """Release the device."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _open(self) -> cv2.VideoCapture | None:
        if self._capture is not None:
            return self._capture
        now = time.monotonic()
        if now < self._next_open:
            return None
        try:  # a /dev/v4l/by-id/... link: today's node, at every (re)open
            target = int(self.device) if self.device.isdigit() else device_node(self.device)
        except OSError as error:
            self._retry_later(now, str(error))
            return None
        capture = cv2.VideoCapture(target)
        if not capture.isOpened():
            capture.release()
            self._retry_later(now, "not available")
            return None
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
        capture.set(cv2.CAP_PROP_FPS, self.fps)
        self._capture = capture
        self._backoff = 0.1
        self._failures = 0
        self.reopens += 1
        return capture

    def _retry_later(self, now: float, why: str) -> None:
        self._next_open = now + self._backoff
        log.warning("camera %s %s; retrying in %.1f s", self.device, why, self._backoff)
        self._backoff = min(2.0 * self._backoff, self.backoff_max)


class FrameFileWriter:
    """Publishes frames by atomically replacing one file (the producer side of ``file``)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._tmp = self.path.with_name(self.path.name + ".tmp")
        self.seq = 0

    def write(self, image: Image, stamp: float) -> None:
        """Make ``image`` (H x W x 3 BGR uint8) the newest frame."""
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"frame must be H x W x 3 uint8, got {image.shape} {image.dtype}")
        self.seq += 1
        height, width = image.shape[:2]
        with open(self._tmp, "wb") as handle:
            handle.write(_HEADER.pack(_MAGIC, self.seq, stamp, height, width))
            handle.write(np.ascontiguousarray(image).tobytes())
        os.replace(self._tmp, self.path)

    def close(self) -> None:
        """Remove the frame file."""
        for path in (self.path, self._tmp):
            path.unlink(missing_ok=True)


class FrameFileSource:
    """Reads the newest frame of a :class:`FrameFileWriter` file, polling for a new one."""

    def __init__(self, path: str | Path, *, poll_interval: float = 0.002) -> None:
        self.path = Path(path)
        self.poll_interval = poll_interval
        self.dropped = 0
        self.bad_files = 0
        self._last_seq: int | None = None
        self._last_id: tuple[int, int] | None = None

    def read(self, timeout: float) -> Frame | None:
        """The next new frame within ``timeout`` s, or None (a torn or foreign file: None)."""
        deadline = time.monotonic() + timeout
        while True:
            frame = self._try_read()
            if frame is not None or time.monotonic() >= deadline:
                return frame
            time.sleep(self.poll_interval)

    def close(self) -> None:
        """Nothing to release: the file belongs to its writer."""

    def _try_read(self) -> Frame | None:
        try:
            status = os.stat(self.path)
        except FileNotFoundError:
            return None
        identity = (status.st_ino, status.st_mtime_ns)
        if identity == self._last_id:
            return None
        self._last_id = identity
        try:
            with open(self.path, "rb") as handle:
                header = handle.read(_HEADER.size)
                magic, seq, stamp, height, width = _HEADER.unpack(header)
                if magic != _MAGIC or not 0 < height * width <= MAX_FRAME_PIXELS:
                    raise ValueError(f"not a frame file (magic {magic!r}, {width}x{height})")
                data = handle.read(height * width * 3)
        except (OSError, ValueError, struct.error) as error:
            self.bad_files += 1
            log.warning("frame file %s unreadable: %s", self.path, error)
            return None
        if len(data) != height * width * 3 or not math.isfinite(stamp):
            self.bad_files += 1
            return None
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.dropped += seq - self._last_seq - 1
        elif self._last_seq is not None and seq <= self._last_seq:
            log.info("frame file %s: sequence restarted at %d", self.path, seq)
        self._last_seq = seq
        image = np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3)
        return Frame(image=image, stamp=stamp, seq=seq)
