"""The systemd units (verified by systemd-analyze where it exists); the install script is in
test_systemd_install.py."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support.processes import ROOT

from drivers.cli import DRIVERS
from sspql.cli import SUBCOMMANDS

SYSTEMD = ROOT / "systemd"
INSTALLED_SSPQL = "/opt/sspql/venv/bin/sspql"
DRIVER_INSTANCES = sorted(p.name.split("@")[1].split(".")[0] for p in SYSTEMD.glob("*@*.d"))


def _settings(*files: Path) -> dict[str, list[str]]:
    """Key -> values of unit files read in order (drop-ins after their unit), comments out."""
    settings: dict[str, list[str]] = {}
    for file in files:
        for line in file.read_text().splitlines():
            if "=" in line and not line.lstrip().startswith(("#", ";", "[")):
                key, value = line.split("=", 1)
                settings.setdefault(key.strip(), []).append(value.strip())
    return settings


def _driver_settings(instance: str) -> dict[str, list[str]]:
    dropins = sorted((SYSTEMD / f"sspql-driver@{instance}.service.d").glob("*.conf"))
    return _settings(SYSTEMD / "sspql-driver@.service", *dropins)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is not installed")
def test_units_pass_systemd_analyze_verify(tmp_path: Path) -> None:
    units = tmp_path / "units"
    shutil.copytree(SYSTEMD, units)
    sspql = Path(sys.executable).with_name("sspql")  # verify wants ExecStart to exist
    for unit in units.glob("*.service"):
        unit.write_text(unit.read_text().replace(INSTALLED_SSPQL, str(sspql)))
    names = ["sspql.target", "sspql-controller.service",
             *(f"sspql-driver@{instance}.service" for instance in DRIVER_INSTANCES)]
    result = subprocess.run(  # noqa: S603
        ["systemd-analyze", "verify", "--man=no", *names],  # noqa: S607
        env={**os.environ, "SYSTEMD_UNIT_PATH": f"{units}:"},
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0 and result.stderr == "", result.stderr


def test_every_unit_is_a_supervised_hardened_notify_service() -> None:
    services = {"controller": _settings(SYSTEMD / "sspql-controller.service")}
    services |= {instance: _driver_settings(instance) for instance in DRIVER_INSTANCES}
    for name, unit in services.items():
        for key, value in {
            "Type": "notify", "Restart": "on-failure", "DynamicUser": "yes",
            "ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes",
            "NoNewPrivileges": "yes", "StandardError": "journal", "IPAddressAllow": "localhost",
        }.items():
            assert unit.get(key) == [value], f"{name}: {key}={unit.get(key)}"
        assert unit["WatchdogSec"][0].endswith("s"), name
    controller = services["controller"]
    assert controller["StateDirectory"] == ["sspql"] and controller["PrivateDevices"] == ["yes"]


def test_each_driver_gets_only_its_own_devices_and_groups() -> None:
    assert sorted(DRIVERS) == DRIVER_INSTANCES  # one instance per registered driver
    assert _settings(SYSTEMD / "sspql-driver@.service")["DevicePolicy"] == ["closed"]
    expected = {
        "can-base": ({"char-ttyACM rw", "char-ttyUSB rw"}, ["dialout"]),
        "sonar": ({"char-ttyACM rw", "char-ttyUSB rw"}, ["dialout"]),
        "camera": ({"char-video4linux rw"}, ["video"]),
    }
    for instance, (devices, groups) in expected.items():
        unit = _driver_settings(instance)
        assert set(unit["DeviceAllow"]) == devices, instance
        assert unit["SupplementaryGroups"] == groups, instance
    assert "AF_CAN" in _driver_settings("can-base")["RestrictAddressFamilies"]


def test_units_start_registered_subcommands_with_the_installed_config() -> None:
    controller = _settings(SYSTEMD / "sspql-controller.service")["ExecStart"][0].split()
    driver = _settings(SYSTEMD / "sspql-driver@.service")["ExecStart"][0].split()
    assert controller[:2] == [INSTALLED_SSPQL, "controller"] and controller[1] in SUBCOMMANDS
    assert driver[:3] == [INSTALLED_SSPQL, "driver", "%i"] and driver[1] in SUBCOMMANDS
    for command in (controller, driver):
        assert command[-2:] == ["--config", "/etc/sspql/robot.toml"]
    target = _settings(SYSTEMD / "sspql.target")["Wants"][0].split()
    assert target == ["sspql-controller.service",
                      *(f"sspql-driver@{name}.service" for name in DRIVERS)]

