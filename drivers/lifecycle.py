"""The lifecycle every driver goes through, after ros2_control's hardware components.

``unconfigured --configure--> inactive --activate--> active --deactivate--> inactive
--cleanup--> unconfigured``; ``shutdown`` from any state ends in ``finalized``. While
``active`` the node runs its read/write cycle. A callback that raises, or a fault reported with
:meth:`Lifecycle.fail`, moves the component to ``error``; its ``on_error`` then decides whether
it recovered (back to ``unconfigured``, ready to be configured again) or not (``finalized``).

The state machine knows nothing of CAN, serial ports or cameras: each driver implements the
:class:`Component` callbacks and the node drives the transitions.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger(__name__)


class State(enum.Enum):
    """Primary lifecycle states (the names ROS 2 uses)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"
    FINALIZED = "finalized"


class Component(Protocol):
    """What a driver implements; each callback may raise to signal failure."""

    def on_configure(self) -> None:
        """Read configuration, open the device (no motion, no publishing of commands)."""

    def on_activate(self) -> None:
        """Start operating: arm motors, start streaming."""

    def on_deactivate(self) -> None:
        """Stop operating but keep the device open (motors idle)."""

    def on_cleanup(self) -> None:
        """Release the device."""

    def on_error(self, error: BaseException) -> bool:
        """Bring the device to a safe state after ``error``; True if it can be configured again."""


class TransitionError(RuntimeError):
    """A transition was asked for in a state that does not allow it."""


_ALLOWED: dict[str, tuple[State, State]] = {
    "configure": (State.UNCONFIGURED, State.INACTIVE),
    "activate": (State.INACTIVE, State.ACTIVE),
    "deactivate": (State.ACTIVE, State.INACTIVE),
    "cleanup": (State.INACTIVE, State.UNCONFIGURED),
}


class Lifecycle:
    """Drives one :class:`Component` through its states and records why it left them."""

    def __init__(self, component: Component, name: str) -> None:
        self.component = component
        self.name = name
        self.state = State.UNCONFIGURED
        self.last_error: BaseException | None = None

    def configure(self) -> None:
        """unconfigured -> inactive (``on_configure``)."""
        self._transition("configure", self.component.on_configure)

    def activate(self) -> None:
        """inactive -> active (``on_activate``)."""
        self._transition("activate", self.component.on_activate)

    def deactivate(self) -> None:
        """active -> inactive (``on_deactivate``)."""
        self._transition("deactivate", self.component.on_deactivate)

    def cleanup(self) -> None:
        """inactive -> unconfigured (``on_cleanup``)."""
        self._transition("cleanup", self.component.on_cleanup)

    def fail(self, error: BaseException) -> None:
        """Enter ``error`` (raised or detected) and let the component try to recover."""
        self.last_error = error
        previous, self.state = self.state, State.ERROR
        log.error("%s: error in state %s: %s", self.name, previous.value, error)
        try:
            recovered = self.component.on_error(error)
        except Exception as nested:  # a failing error handler must not hide the first error
            log.exception("%s: on_error failed: %s", self.name, nested)
            recovered = False
        self.state = State.UNCONFIGURED if recovered else State.FINALIZED

    def shutdown(self) -> None:
        """Leave whatever state we are in for ``finalized``, deactivating and cleaning up first."""
        if self.state is State.ACTIVE:
            self._quietly(self.component.on_deactivate)
            self.state = State.INACTIVE
        if self.state is State.INACTIVE:
            self._quietly(self.component.on_cleanup)
        self.state = State.FINALIZED

    def _transition(self, name: str, callback: Callable[[], None]) -> None:
        source, target = _ALLOWED[name]
        if self.state is not source:
            raise TransitionError(
                f"{self.name}: cannot {name} in state {self.state.value} (needs {source.value})"
            )
        try:
            callback()
        except Exception as error:
            self.fail(error)
            raise
        self.state = target
        log.info("%s: %s -> %s", self.name, source.value, target.value)

    def _quietly(self, callback: Callable[[], None]) -> None:
        try:
            callback()
        except Exception:
            log.exception("%s: error during shutdown", self.name)
