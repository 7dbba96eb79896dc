"""The ODrive pair behind an emulated SLCAN adapter (a pseudo-terminal), served in real time
on a thread of its own: what a CAN base driver talks to in the tests across a real pty."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from sim.emulators.odrive import OdrivePair
from sim.emulators.slcan import SlcanPty


class OdriveAdapter:
    """Nodes 0 and 1 on the adapter side of an :class:`SlcanPty` (with a udev-style ``link``
    to it if given). ``frames`` counts the frames the pair received since the last
    :meth:`replug`; :meth:`noise` and :meth:`replug` take the lock the serving thread holds."""

    def __init__(self, link: Path | None = None) -> None:
        self.device = SlcanPty(link=link)
        self.odrive = OdrivePair(self.device, (0, 1))
        self.frames = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                frame = self.device.recv(timeout=0.0)
                while frame is not None:
                    self.frames += 1
                    self.odrive.handle(frame)
                    frame = self.device.recv(timeout=0.0)
                self.odrive.advance(time.monotonic())
            time.sleep(0.001)

    def noise(self, data: bytes) -> None:
        """Raw bytes from the adapter, as line noise would put them on the wire."""
        with self._lock:
            self.device.write_raw(data)

    def replug(self) -> None:
        """Unplug and plug the adapter back in (a new pty under the same link)."""
        with self._lock:
            self.device.replug()
            self.frames = 0

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.device.shutdown()
