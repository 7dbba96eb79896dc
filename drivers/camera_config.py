"""The camera driver's configuration: intrinsics, colour targets, segmentation, frame source.

Apart from :mod:`drivers.camera` so that a process reading a deployment file (every node
through :mod:`sspql.config`) does not load OpenCV for it; the frame source is opened here
only when the driver asks (:meth:`CameraDriverConfig.open_source`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Literal

import msgspec

from drivers.camera_model import ObjectShape, column_bearing, range_from_size
from drivers.runner import Device, resolve_path

if TYPE_CHECKING:
    from drivers.frames import FrameSource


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
        from drivers.frames import FrameFileSource, OpenCvSource  # OpenCV, when a driver opens it

        if self.source == "file":
            return FrameFileSource(self.device)
        size = self.segmenter.intrinsics
        return OpenCvSource(self.device, width=size.width, height=size.height, fps=self.fps)
