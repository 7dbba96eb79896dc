"""Key expressions (interfaces.keys) and Zenoh session set-up (interfaces.session)."""

from __future__ import annotations

import msgspec
import pytest

from interfaces.keys import Keys
from interfaces.session import ZenohConfig, is_loopback, loopback, zenoh_config


def test_keys_are_versioned_robot_scoped_and_refuse_bad_names() -> None:
    keys = Keys("r2")
    assert keys.cmd_vel == "sspql/@v1/r2/base/cmd_vel"
    assert keys.sonar_geometry == "sspql/@v1/r2/sonar/geometry"
    assert keys.alive("sim-base") == "sspql/@v1/r2/alive/sim-base"
    assert keys.node_of(keys.alive("sim-base")) == "sim-base"
    assert keys.fault("can-base") == "sspql/@v1/r2/fault/can-base"
    for bad in ("", "a/b", "*", "**", "$x", "-a", "a b", "@v2"):
        with pytest.raises(ValueError, match="robot name"):
            Keys(bad)
    with pytest.raises(ValueError, match="not a liveliness key"):
        keys.node_of("sspql/@v1/other/alive/x")


def test_zenoh_config_is_loopback_only_unless_allowed() -> None:
    conf = zenoh_config(ZenohConfig(listen=[loopback(7447)]))
    assert msgspec.json.decode(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert msgspec.json.decode(conf.get_json("scouting/multicast/enabled")) is False
    assert msgspec.json.decode(conf.get_json("scouting/gossip/enabled")) is False
    assert is_loopback("tcp/[::1]:7447") and is_loopback("tcp/localhost:1")
    with pytest.raises(ValueError, match="not on loopback"):
        zenoh_config(ZenohConfig(connect=["tcp/192.168.1.5:7447"]))
    zenoh_config(ZenohConfig(connect=["tcp/192.168.1.5:7447"], allow_remote=True))
    with pytest.raises(ValueError, match="host:port"):
        zenoh_config(ZenohConfig(listen=["tcp/127.0.0.1"]))
    with pytest.raises(ValueError, match="does not exist"):
        zenoh_config(ZenohConfig(config_file="/nonexistent/zenoh.json5"))
