"""pymavlink, imported in the one place that selects MAVLink 2 and the ``common`` dialect.

pymavlink reads ``MAVLINK20`` and ``MAVLINK_DIALECT`` when ``pymavlink.mavutil`` is first
imported; OBSTACLE_DISTANCE (330) exists only in MAVLink 2. Every module of ours that speaks
MAVLink (the sonar driver, the sonar emulator) imports ``mavutil`` and ``mavlink`` from here.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
os.environ["MAVLINK_DIALECT"] = "common"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported elsewhere before us
    mavutil.set_dialect("common")

__all__ = ["mavlink", "mavutil"]
