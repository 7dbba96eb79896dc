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
segmentation time, which the node reports in its status. Its configuration is
:mod:`drivers.camera_config`.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from cv2.typing import MatLike

from drivers.camera_config import CameraDriverConfig, ColourTarget, HsvRange, SegmenterConfig
from drivers.frames import FrameSource, Image
from drivers.runner import driver_main
from interfaces.keys import Keys
from interfaces.messages import Blob, BlobColour, BlobList
from runtime.node import Event, Node

log = logging.getLogger(__name__)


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
