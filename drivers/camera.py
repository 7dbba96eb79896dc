"""The colour camera: frames in, HSV segmentation, ``BlobList`` out (Player's blobfinder).

:class:`BlobSegmenter` finds the box and the goal marker in a BGR frame by their configured
HSV ranges (hue 0-179 as OpenCV has it; a range whose lower hue exceeds its upper wraps
through red), keeps the largest connected region of each colour, and reports it the way the
simulated camera does (``sim.sensors.Camera``): ``bearing`` the centre of the region's
horizontal angular extent (rad, left positive), ``size`` that extent (rad), ``range`` (m)
from the size and the object's known width and shape: a face of ``width`` seen face-on for
the box (centre half a width behind the face), a cylinder of diameter ``width`` for the
marker. Angles and range come from the pinhole model the simulator shares
(:mod:`drivers.camera_model`) with the intrinsics in the configuration (``fx``, ``cx``;
pixel centres at integer coordinates). Frames come from :mod:`drivers.frames`;
:class:`CameraPipeline` joins source and segmenter and measures frame rate, drops and
segmentation time, which the node reports in its status.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import msgspec
import numpy as np
from cv2.typing import MatLike

from drivers.camera_model import ObjectShape, column_bearing, range_from_size
from drivers.frames import FrameFileSource, FrameSource, Image, OpenCvSource
from drivers.runner import (
    Device,
    driver_main,
    resolve_path,
)
from interfaces.keys import Keys
from interfaces.messages import Blob, BlobColour, BlobList
from runtime.node import Event, Node

log = logging.getLogger(__name__)


class Intrinsics(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Pinhole camera calibration: image size (px), focal lengths and principal point (px)."""

    width: int = 640
    height: int = 480
    fx: float = 554.26
    fy: float = 554.26
    cx: float = 319.5
    cy: float = 239.5

    def __post_init__(self) -> None:
        if not (self.width > 0 and self.height > 0 and self.fx > 0 and self.fy > 0):
            raise ValueError("Intrinsics need a positive image size and focal lengths")

    def bearing(self, u: float) -> float:
        """Bearing (rad, left positive) of image column ``u`` (px)."""
        return column_bearing(u, centre=self.cx, focal=self.fx)


class HsvRange(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Inclusive HSV bounds (H 0-179, S and V 0-255); ``lower[0] > upper[0]`` wraps hue."""

    lower: tuple[int, int, int]
    upper: tuple[int, int, int]

    def __post_init__(self) -> None:
        for name, bound in (("lower", self.lower), ("upper", self.upper)):
            if not (0 <= bound[0] <= 179 and 0 <= bound[1] <= 255 and 0 <= bound[2] <= 255):
                raise ValueError(f"HsvRange.{name} {bound} outside H 0-179, S/V 0-255")
        if self.lower[1] > self.upper[1] or self.lower[2] > self.upper[2]:
            raise ValueError(f"HsvRange lower {self.lower} above upper {self.upper}")


class ColourTarget(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One object to find: its colour ranges, known width (m) and shape for the range."""

    ranges: list[HsvRange]
    width: float
    shape: ObjectShape

    def __post_init__(self) -> None:
        if not self.ranges:
            raise ValueError("ColourTarget needs at least one HSV range")
        if not self.width > 0:
            raise ValueError(f"ColourTarget.width must be positive, got {self.width}")

    def range_from_size(self, size: float) -> float:
        """Distance (m) to the object's centre when it spans ``size`` rad."""
        return range_from_size(self.shape, self.width, size)


BOX_TARGET = ColourTarget(
    ranges=[HsvRange(lower=(170, 120, 70), upper=(10, 255, 255))], width=0.3, shape="face"
)
"""The red box (0.3 m side); red straddles hue 0, so the range wraps."""

GOAL_TARGET = ColourTarget(
    ranges=[HsvRange(lower=(45, 100, 50), upper=(80, 255, 255))], width=0.4, shape="cylinder"
)
"""The green goal marker (a 0.4 m cylinder)."""


class SegmenterConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Intrinsics, targets, smallest region kept (px) and farthest range reported (m)."""

    intrinsics: Intrinsics = Intrinsics()
    box: ColourTarget = BOX_TARGET
    goal: ColourTarget = GOAL_TARGET
    min_area: int = 30
    max_range: float = 6.0


class FrameError(ValueError):
    """A frame that cannot be segmented (wrong shape, type or size)."""


@dataclass
class SegmentationTiming:
    """Accumulated segmentation time (s) over ``frames`` frames."""

    frames: int = 0
    total: float = 0.0

    @property
    def mean(self) -> float:
        """Mean time per frame (s)."""
        return self.total / self.frames if self.frames else 0.0


class BlobSegmenter:
    """HSV colour segmentation of BGR frames into :class:`~interfaces.messages.Blob` lists."""

    def __init__(self, config: SegmenterConfig | None = None) -> None:
        self.config = config or SegmenterConfig()
        self.timing = SegmentationTiming()
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
        self._targets: tuple[tuple[BlobColour, ColourTarget], ...] = (
            ("box", self.config.box),
            ("goal", self.config.goal),
        )

    def segment(self, image: Image) -> list[Blob]:
        """Blobs of one frame, largest region per colour; raises :class:`FrameError`."""
        self._check(image)
        started = time.perf_counter()
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        blobs: list[Blob] = []
        for colour, target in self._targets:
            blob = self._find(hsv, colour, target)
            if blob is not None:
                blobs.append(blob)
        self.timing.frames += 1
        self.timing.total += time.perf_counter() - started
        return blobs

    def _check(self, image: object) -> None:
        intrinsics = self.config.intrinsics
        if not isinstance(image, np.ndarray):
            raise FrameError(f"frame is a {type(image).__name__}, not an array")
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise FrameError(f"frame must be H x W x 3 uint8 BGR, got {image.shape} {image.dtype}")
        if image.shape[:2] != (intrinsics.height, intrinsics.width):
            raise FrameError(
                f"frame is {image.shape[1]}x{image.shape[0]}, calibration is "
                f"{intrinsics.width}x{intrinsics.height}"
            )

    def _find(self, hsv: MatLike, colour: BlobColour, target: ColourTarget) -> Blob | None:
        mask = _in_range(hsv, target.ranges[0])
        for hsv_range in target.ranges[1:]:
            mask = cv2.bitwise_or(mask, _in_range(hsv, hsv_range))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        count, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count < 2:
            return None
        areas = stats[1:, cv2.CC_STAT_AREA]
        best = 1 + int(np.argmax(areas))
        if stats[best, cv2.CC_STAT_AREA] < self.config.min_area:
            return None
        left_px = float(stats[best, cv2.CC_STAT_LEFT]) - 0.5
        right_px = left_px + float(stats[best, cv2.CC_STAT_WIDTH])
        intrinsics = self.config.intrinsics
        left, right = intrinsics.bearing(left_px), intrinsics.bearing(right_px)
        size = left - right
        distance = target.range_from_size(size)
        if distance > self.config.max_range:
            return None
        return Blob(colour=colour, bearing=0.5 * (left + right), size=size, range=distance)


def _in_range(hsv: MatLike, hsv_range: HsvRange) -> MatLike:
    lower, upper = hsv_range.lower, hsv_range.upper
    if lower[0] <= upper[0]:
        return cv2.inRange(hsv, np.array(lower), np.array(upper))
    # hue wraps through 0 (red): [lower, 179] or [0, upper]
    high = cv2.inRange(hsv, np.array(lower), np.array((179, upper[1], upper[2])))
    low = cv2.inRange(hsv, np.array((0, lower[1], lower[2])), np.array(upper))
    return cv2.bitwise_or(high, low)


class CameraDriverConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Frame source and segmentation of the camera driver.

    ``source = "opencv"``: ``device`` is a V4L2 path (``/dev/video0``), an index or a video
    file; ``source = "file"``: ``device`` is the frame file a producer (the HIL emulator)
    replaces. ``fps`` is requested from the device.
    """

    source: Literal["opencv", "file"] = "opencv"
    device: str = "/dev/video0"
    fps: float = 10.0
    segmenter: SegmenterConfig = SegmenterConfig()

    def __post_init__(self) -> None:
        if not self.device:
            raise ValueError("CameraDriverConfig.device must not be empty")
        if not self.fps > 0:
            raise ValueError(f"CameraDriverConfig.fps must be positive, got {self.fps}")

    def hardware(self) -> Device:
        """What frames come from: a V4L2 device (an index ``N`` is ``/dev/videoN``) or
        video file, or the frame file."""
        if self.source == "file":
            return Device(f"camera frame file {self.device}", self.device)
        path = f"/dev/video{self.device}" if self.device.isdigit() else self.device
        return Device(f"camera {self.device}", path)

    def resolved(self, base: Path) -> CameraDriverConfig:
        """This config with a ``device`` path relative to ``base``, the deployment file's
        folder (an index stays an index)."""
        if self.device.isdigit():
            return self
        return msgspec.structs.replace(self, device=resolve_path(self.device, base))

    def open_source(self) -> FrameSource:
        """The configured frame source."""
        if self.source == "file":
            return FrameFileSource(self.device)
        size = self.segmenter.intrinsics
        return OpenCvSource(self.device, width=size.width, height=size.height, fps=self.fps)


@dataclass
class CameraStats:
    """Frames segmented, frames refused as malformed, and the measured frame rate (Hz)."""

    frames: int = 0
    bad_frames: int = 0
    fps: float = 0.0


class CameraPipeline:
    """Frame source -> segmenter -> ``BlobList`` stamped with the frame's time."""

    def __init__(self, source: FrameSource, segmenter: BlobSegmenter) -> None:
        self.source = source
        self.segmenter = segmenter
        self.stats = CameraStats()
        self._times: deque[float] = deque(maxlen=30)

    @property
    def dropped(self) -> int:
        """Frames the source lost (failed reads, sequence gaps)."""
        return self.source.dropped

    def poll(self, timeout: float) -> BlobList | None:
        """The blobs of the next frame within ``timeout`` s; None without a (usable) frame."""
        frame = self.source.read(timeout)
        if frame is None:
            return None
        try:
            blobs = self.segmenter.segment(frame.image)
        except FrameError as error:
            self.stats.bad_frames += 1
            log.warning("camera frame %d refused: %s", frame.seq, error)
            return None
        self.stats.frames += 1
        self._times.append(time.monotonic())
        if len(self._times) > 1:
            self.stats.fps = (len(self._times) - 1) / max(self._times[-1] - self._times[0], 1e-9)
        return BlobList(blobs=blobs, stamp=frame.stamp)

    def close(self) -> None:
        """Release the source."""
        self.source.close()


NAME = "camera"
"""Node name (liveliness token ``alive/camera``)."""


class CameraDriver:
    """The camera as a node component: ``camera/blobs`` for every frame."""

    def __init__(self, config: CameraDriverConfig, keys: Keys) -> None:
        self.config = config
        self.keys = keys
        self.pipeline: CameraPipeline | None = None

    def on_configure(self) -> None:
        self.pipeline = CameraPipeline(
            self.config.open_source(), BlobSegmenter(self.config.segmenter)
        )

    def on_activate(self) -> None:
        """Frames flow as soon as the source is open."""

    def on_deactivate(self) -> None:
        """Nothing to stop."""

    def on_cleanup(self) -> None:
        if self.pipeline is not None:
            self.pipeline.close()
        self.pipeline = None

    def on_error(self, error: BaseException) -> bool:
        self.on_cleanup()
        return True

    def declare(self, node: Node) -> None:
        """The camera takes no inputs."""

    def handle(self, event: Event, now: float) -> None:
        """The camera takes no commands."""

    def cycle(self, node: Node, now: float) -> float:
        assert self.pipeline is not None
        blobs = self.pipeline.poll(0.02)
        if blobs is not None:
            node.publish(self.keys.camera_blobs, blobs)
        return 0.0

    def status(self) -> str:
        if self.pipeline is None:
            return "no source"
        stats, timing = self.pipeline.stats, self.pipeline.segmenter.timing
        return (
            f"{stats.fps:.1f} fps; frames {stats.frames} dropped {self.pipeline.dropped} "
            f"bad {stats.bad_frames}; segmentation {1e3 * timing.mean:.2f} ms/frame"
        )


main = driver_main(NAME, __doc__, CameraDriverConfig, CameraDriver)
"""``sspql driver camera [--config FILE] [options]`` (:func:`drivers.runner.driver_main`)."""
