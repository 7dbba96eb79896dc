"""The base's deadman (drivers.safety): clamps, times out, obeys the e-stop and shutdown."""

from __future__ import annotations

import math

import pytest

from drivers.safety import Applied, Deadman
from interfaces.messages import CmdVel, EStop


def test_deadman_clamps_times_out_and_obeys_estop_and_shutdown() -> None:
    deadman = Deadman(0.5, max_linear=0.3, max_angular=1.0)
    assert deadman.apply(0.0).halted == "no command yet"
    deadman.accept(CmdVel(linear=2.0, angular=-5.0), now=10.0)
    applied = deadman.apply(10.2)
    assert (applied.linear, applied.angular, applied.halted) == (0.3, -1.0, "")
    assert deadman.apply(10.6).halted.endswith("(deadman)")
    assert deadman.apply(10.6).linear == 0.0
    deadman.accept(CmdVel(linear=0.1, angular=0.0), now=11.0)
    deadman.estop(EStop(engaged=True, reason="test"))
    assert deadman.apply(11.1) == Applied(0.0, 0.0, "e-stop: test")
    deadman.estop(EStop(engaged=False))
    assert deadman.apply(11.1).linear == 0.1
    deadman.shutdown()
    assert deadman.apply(11.1).halted == "shutdown"
    with pytest.raises(ValueError, match="timeout_s"):
        Deadman(math.nan, 1.0, 1.0)
