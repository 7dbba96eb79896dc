"""The base's own safety: what velocity a base applies, whatever the controller does.

Every base (the simulated one, the CAN driver) routes commands through a :class:`Deadman`:
speeds are clamped to configured limits; a command older than the deadman time, an engaged
e-stop or a shutdown gives zero velocity. It is a plain object driven by the node's loop with
monotonic time, so it is tested without Zenoh or clocks.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from interfaces.messages import CmdVel, EStop


@dataclass(frozen=True, slots=True)
class Applied:
    """The velocity to apply now (m/s, rad/s) and, when it is forced to zero, why."""

    linear: float
    angular: float
    halted: str = ""
    """Empty while the controller's command is applied; else the reason for zero."""


class Deadman:
    """Clamps commands, and zeroes them on timeout, e-stop or shutdown.

    ``timeout_s``: a command older than this is dropped (no command yet counts as too old).
    ``max_linear`` (m/s) and ``max_angular`` (rad/s) bound the magnitude of what is applied.
    """

    def __init__(
        self,
        timeout_s: float,
        max_linear: float,
        max_angular: float,
        *,
        logger: logging.Logger | None = None,
    ) -> None:
        for name, value in (
            ("timeout_s", timeout_s),
            ("max_linear", max_linear),
            ("max_angular", max_angular),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Deadman {name} must be finite and > 0, got {value}")
        self.timeout_s = timeout_s
        self.max_linear = max_linear
        self.max_angular = max_angular
        self.log = logger or logging.getLogger("sspql.deadman")
        self._command: CmdVel | None = None
        self._received = -math.inf
        self._estop: EStop | None = None
        self._shutdown = False
        self._last_reason = "no command yet"

    def accept(self, command: CmdVel, now: float) -> None:
        """Take ``command`` as the latest, received at monotonic time ``now`` (s)."""
        self._command = command
        self._received = now

    def estop(self, message: EStop) -> None:
        """Engage or release the e-stop; while engaged every command gives zero."""
        if message.engaged != self.estopped:
            self.log.warning(
                "e-stop %s%s",
                "engaged" if message.engaged else "released",
                f": {message.reason}" if message.reason else "",
            )
        self._estop = message if message.engaged else None

    @property
    def estopped(self) -> bool:
        """True while an e-stop is engaged."""
        return self._estop is not None

    def shutdown(self) -> None:
        """Hold zero from now on (the node is exiting)."""
        self._shutdown = True

    def apply(self, now: float) -> Applied:
        """The velocity to apply at ``now``: the clamped command, or zero with the reason."""
        reason = self._halt_reason(now)
        if reason != self._last_reason:
            if reason:
                self.log.warning("base halted: %s", reason)
            else:
                self.log.info("base commanded again")
            self._last_reason = reason
        if reason or self._command is None:
            return Applied(0.0, 0.0, reason)
        return Applied(
            _clamp(self._command.linear, self.max_linear),
            _clamp(self._command.angular, self.max_angular),
        )

    def _halt_reason(self, now: float) -> str:
        if self._shutdown:
            return "shutdown"
        if self._estop is not None:
            return f"e-stop{f': {self._estop.reason}' if self._estop.reason else ''}"
        if self._command is None:
            return "no command yet"
        if now - self._received > self.timeout_s:
            return f"no command for {self.timeout_s:g} s (deadman)"
        return ""


def _clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)
