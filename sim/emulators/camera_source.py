"""The camera at wire level for the HIL run: rendered frames of the world in a frame file.

:class:`CameraEmulator` renders the world with :class:`sim.render.FrameRenderer` (the same
geometry, clipping and occlusion as the camera model) and makes each frame the newest one of
a frame file (:class:`drivers.frames.FrameFileWriter`), which the camera driver reads with its
``file`` frame source, in another process, exactly as it would take frames from a device.
"""

from __future__ import annotations

from pathlib import Path

from drivers.frames import FrameFileWriter
from sim.render import FrameRenderer
from sim.world import World


class CameraEmulator:
    """Renders ``world`` into the frame file at ``path`` on each :meth:`publish`."""

    def __init__(self, path: str | Path, renderer: FrameRenderer) -> None:
        self.renderer = renderer
        self.writer = FrameFileWriter(path)

    @property
    def path(self) -> Path:
        """The frame file the driver reads."""
        return self.writer.path

    def publish(self, world: World, stamp: float) -> None:
        """Render ``world`` now and make it the newest frame (``stamp``: monotonic s)."""
        self.writer.write(self.renderer.render(world), stamp)

    def close(self) -> None:
        """Remove the frame file."""
        self.writer.close()
