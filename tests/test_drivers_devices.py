"""Devices behind udev-style links: unplugged, back under another node, found again.

A sonar ring, an SLCAN adapter or a camera is configured by a stable link (as
``/dev/serial/by-id/...``); the emulators play the device on pseudo-terminals (or image
files) and re-point the link at a new node, as udev does when a USB device re-enumerates.
The drivers must follow the link at each reconnect. Also: the HIL emulator takes over links
a killed run left behind, and an SLCAN write that went out whole is not a send error, however
late it returns.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import cv2
import numpy as np
import pytest
from can.interfaces.slcan import slcanBus
from support.odrive import OdriveAdapter
from support.processes import ROOT
from support.waiting import wait_for

import drivers.can_base
from drivers.camera import BlobSegmenter, CameraPipeline
from drivers.can_base import CanBase, CanBaseConfig, CanBaseDriver, CanBusConfig
from drivers.devices import device_node
from drivers.frames import OpenCvSource
from drivers.runner import resolve_path, run_driver
from drivers.slcan import SlcanBus
from drivers.sonar import SonarRingReader
from drivers.sonar_config import SonarDriverConfig
from interfaces.keys import Keys
from interfaces.messages import N_SONARS, CmdVel, SonarScan
from interfaces.session import ZenohConfig, loopback, open_session
from sim.emulators.hil import HilWorld
from sim.emulators.pty import Pty
from sim.emulators.slcan import SlcanPty
from sim.emulators.sonar_ring import SonarRingPty
from sim.render import FrameRenderer
from sim.world import Pose, World
from sspql.config import load
from sspql.nodes import SECTIONS

SCAN = SonarScan(
    ranges=[1.5] * N_SONARS, ages=[0.0] * N_SONARS, valid=[True] * N_SONARS, max_range=5.0,
    stamp=0.0,
)  # fmt: skip


def test_a_configured_link_stays_a_link_and_is_followed_when_opened(tmp_path: Path) -> None:
    (tmp_path / "config").mkdir()
    first, second = Pty(), Pty()
    try:
        link = tmp_path / "dev" / "ttyRING"
        link.parent.mkdir()
        link.symlink_to(first.path)
        configured = resolve_path("../dev/ttyRING", tmp_path / "config")  # as each main does
        assert configured == str(link)  # not the node it names today
        assert device_node(configured) == first.path
        link.unlink()
        link.symlink_to(second.path)  # the device came back under another node
        assert device_node(configured) == second.path
        assert device_node(first.path) == first.path  # a node is taken as it is
    finally:
        first.close()
        second.close()
    with pytest.raises(FileNotFoundError, match=f"{link} points to {second.path}"):
        device_node(configured)  # unplugged, the link not yet removed


def test_sonar_reconnects_to_the_new_node_behind_its_link(tmp_path: Path) -> None:
    # a by-path name, colons and all: pymavlink would take the link itself for a UDP address
    link = tmp_path / "pci-0000:00:14.0-usb-0:1:1.0-port0"
    ring = SonarRingPty(SonarDriverConfig().geometry(), link=link)
    reader = SonarRingReader(
        SonarDriverConfig(port=str(link), reconnect_initial=0.02, reconnect_max=0.1)
    )

    def fresh_scan() -> bool:
        ring.send_scan(SCAN, 0)
        scan = reader.poll(0.02, time.monotonic)
        return scan is not None and all(scan.valid)

    try:
        wait_for(fresh_scan, 3.0, "scans from the ring", interval=0.005)
        old = ring.path
        ring.replug()
        assert ring.path != old and os.readlink(link) == ring.path
        wait_for(lambda: fresh_scan() and reader.stats.reconnects == 2, 5.0, "scans after replug",
                 interval=0.005)
        assert reader.stats.io_errors >= 1
    finally:
        reader.close()
        ring.close()
    assert not link.exists()


def test_can_driver_reopens_its_adapter_under_a_new_node(
    tmp_path: Path, loopback_port: int
) -> None:
    link = tmp_path / "usb-CANable_1234-if00"
    adapter = OdriveAdapter(link)
    config = CanBaseConfig(
        bus=CanBusConfig(interface="slcan", channel=str(link), options={"sleep_after_open": 0}),
        bus_reset_s=0.3,
    )
    driver = CanBaseDriver(config, Keys("devices"))
    stop = threading.Event()
    endpoint = loopback(loopback_port)
    try:
        with open_session(ZenohConfig(listen=[endpoint])):
            thread = threading.Thread(
                target=run_driver,
                args=(driver, ZenohConfig(connect=[endpoint]), Keys("devices"), "can-base"),
                kwargs={"stop": stop, "retry_s": 0.1},
                daemon=True,
            )
            thread.start()
            try:
                wait_for(lambda: driver.base is not None and driver.base.stats.frames_in > 20, 10.0,
                         "encoder frames from the adapter", interval=0.005)  # fmt: skip
                before = driver.base
                old = adapter.device.path
                adapter.replug()
                assert adapter.device.path != old
                wait_for(
                    lambda: driver.base is not None and driver.base is not before
                    and driver.base.stats.frames_in > 20 and adapter.frames > 5,
                    10.0,
                    "frames both ways through the new node",
                    interval=0.005,
                )  # fmt: skip
                assert adapter.device.channel_open
            finally:
                stop.set()
                thread.join(timeout=10)
    finally:
        adapter.close()
    assert not thread.is_alive()


def test_camera_reopens_its_device_link_at_the_new_node(tmp_path: Path) -> None:
    world, renderer = World(seed=0), FrameRenderer(seed=0)
    world.reset(robot=Pose(1.0, 2.0, 0.0), box=Pose(2.0, 2.0, 0.0))
    box_only = renderer.render(world)
    world.reset(robot=Pose(1.0, 2.0, np.pi), box=Pose(2.0, 2.0, 0.0))
    nothing = renderer.render(world)  # facing away
    for name, image in (("video0.png", box_only), ("video1.png", nothing)):
        assert cv2.imwrite(str(tmp_path / name), image)
    link = tmp_path / "usb-Camera_5678-video-index0"
    link.symlink_to(tmp_path / "video0.png")
    pipeline = CameraPipeline(OpenCvSource(str(link), reopen_after=2), BlobSegmenter())
    try:
        seen = pipeline.poll(0.1)
        assert seen is not None and [blob.colour for blob in seen.blobs] == ["box"]
        link.unlink()
        link.symlink_to(tmp_path / "video1.png")  # replugged: another node behind the link
        later = [pipeline.poll(0.0) for _ in range(3)]  # two failed reads, then a reopen
        assert later[:2] == [None, None]
        assert later[2] is not None and later[2].blobs == []  # the new device's picture
        assert pipeline.source.dropped == 2
    finally:
        pipeline.close()
    link.unlink()
    link.symlink_to(tmp_path / "gone.png")  # dangling: refused by name, retried, no raise
    missing = OpenCvSource(str(link))
    assert missing.read(0.0) is None and missing.reopens == 0


def hil_config(tmp_path: Path) -> Path:
    """config/hil.toml with its device paths relative, in ``tmp_path/run``."""
    text = (ROOT / "config" / "hil.toml").read_text()
    (tmp_path / "config").mkdir()
    path = tmp_path / "config" / "hil.toml"
    path.write_text(text.replace("../runs/hil/", "../run/"))
    return path


def test_hil_world_takes_over_links_a_killed_run_left(tmp_path: Path) -> None:
    config = hil_config(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    live = Pty()  # someone else's pty, named by the stale link: must not be touched
    (run / "can.tty").symlink_to(live.path)
    (run / "sonar.tty").symlink_to("/dev/pts/no-such-pty")
    hardware = SECTIONS["hil-world"](load(config)).config
    assert hardware.sonar.port == str(run / "sonar.tty")
    try:
        world = HilWorld(hardware)
        try:
            assert os.readlink(run / "can.tty") == world.can.path != live.path
            assert os.readlink(run / "sonar.tty") == world.sonar.path
            assert device_node(hardware.can_base.bus.channel) == world.can.path
        finally:
            world.close()
        assert os.path.exists(live.path)
        assert not (run / "can.tty").is_symlink() and not (run / "sonar.tty").is_symlink()
        (run / "sonar.tty").write_text("a real file")
        with pytest.raises(FileExistsError, match="sonar.tty exists and is not a symlink"):
            HilWorld(hardware)
        assert not (run / "can.tty").exists()  # the adapter made first was taken down again
    finally:
        live.close()


# -- SLCAN writes under CPU starvation -----------------------------------------------------


@pytest.fixture
def adapter_pty() -> Iterator[SlcanPty]:
    device = SlcanPty()
    try:
        yield device
    finally:
        device.shutdown()


def _lines(device: SlcanPty) -> list[can.Message]:
    """Frames the adapter has received (read until the line is quiet)."""
    frames = []
    while (frame := device.recv(timeout=0.05)) is not None:
        frames.append(frame)
    return frames


@pytest.mark.parametrize("bus_class", [slcanBus, SlcanBus])
def test_a_frame_written_whole_is_no_send_error_however_late(
    bus_class: type[slcanBus], adapter_pty: SlcanPty, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A send timeout shorter than any write stands for a process descheduled mid-write:
    pyserial raises after a complete write (pyserial #281) and python-can's slcan bus
    turns it into an error; :class:`SlcanBus` counts only bytes left unsent."""
    bus = bus_class(adapter_pty.path, sleep_after_open=0)
    monkeypatch.setattr(drivers.can_base, "SEND_TIMEOUT_S", 1e-9)
    try:
        base = CanBase(CanBaseConfig(), bus)
        base.start(0.0)  # 6 frames: clear errors, controller mode, closed loop, per axis
        base.command(CmdVel(0.2, 0.0), 0.01)  # 2 more
        frames = _lines(adapter_pty)
    finally:
        bus.serialPortOrig.write_timeout = None  # or python-can's own bus fails to close too
        bus.shutdown()
    assert len(frames) == 8  # every frame reached the adapter, whole
    if bus_class is SlcanBus:
        assert (base.stats.frames_out, base.stats.send_errors) == (8, 0)
    else:  # the failure this fixes: errors for frames that were sent
        assert (base.stats.frames_out, base.stats.send_errors) == (0, 8)


def test_a_send_that_finds_no_room_is_counted_with_what_was_left(adapter_pty: SlcanPty) -> None:
    bus = SlcanBus(adapter_pty.path, sleep_after_open=0)
    try:
        base = CanBase(CanBaseConfig(), bus)
        base.start(0.0)  # 6 frames, then 2 per command
        for tick in range(5000):  # the adapter reads nothing: the line fills up
            base.command(CmdVel(0.2, 0.0), 0.01 * tick)
            if base.stats.send_errors:
                break
        assert base.stats.send_errors >= 1 and base.stats.frames_out > 100
        assert base.stats.frames_out + base.stats.send_errors == 6 + 2 * (tick + 1)
        with pytest.raises(can.CanOperationError) as failed:
            bus.send(can.Message(arbitration_id=0x00D, is_extended_id=False), timeout=0.01)
        assert "bytes not sent" in str(failed.value.__cause__)
        received = len(_lines(adapter_pty))  # a torn line spoils the one after it
        assert base.stats.frames_out - 1 <= received <= base.stats.frames_out
    finally:
        _lines(adapter_pty)  # room for python-can's closing line
        bus.shutdown()


def test_bus_config_opens_slcan_through_the_fixed_bus(
    adapter_pty: SlcanPty, tmp_path: Path
) -> None:
    link = tmp_path / "ttyCAN"
    link.symlink_to(adapter_pty.path)
    bus = CanBusConfig(
        interface="slcan", channel=f"{link}@115200", options={"sleep_after_open": 0}
    ).open()
    try:
        assert isinstance(bus, SlcanBus)
        assert bus.serialPortOrig.port == adapter_pty.path  # the node, the baud kept apart
        _lines(adapter_pty)  # the adapter takes the bit rate and "open" lines
        assert adapter_pty.channel_open and adapter_pty.bitrate_command == "S6"
    finally:
        bus.shutdown()
    virtual = CanBusConfig(interface="virtual", channel=f"v-{uuid.uuid4().hex}").open()
    try:
        assert not isinstance(virtual, SlcanBus)
    finally:
        virtual.shutdown()


def test_a_dangling_adapter_link_fails_configure_naming_both_paths(tmp_path: Path) -> None:
    """Configure fails (the node's loop retries it) with a message, not a traceback."""
    link = tmp_path / "ttyCAN"
    link.symlink_to(tmp_path / "ttyACM7")
    driver = CanBaseDriver(
        CanBaseConfig(bus=CanBusConfig(interface="slcan", channel=str(link))), Keys("devices")
    )
    with pytest.raises(FileNotFoundError, match="ttyCAN points to .*ttyACM7.*unplugged"):
        driver.on_configure()
    assert driver.base is None
