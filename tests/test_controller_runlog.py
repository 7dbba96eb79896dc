"""The run log: rows come back exactly, damage costs only the damaged rows, and a log that
cannot be written never stops control."""

from __future__ import annotations

import argparse
import logging
import struct
from pathlib import Path

import numpy as np
import pytest

from controller.runlog import (
    MAGIC,
    End,
    RunLogWriter,
    RunRecorder,
    Start,
    Tick,
    from_arguments,
    read_rows,
)
from interfaces.messages import Blob, BlobList, CmdVel, Odometry, SonarScan
from runtime.recording.stream import Stamp


def odom(tick: int) -> Odometry:
    return Odometry(x=0.1 * tick, y=-2.0, theta=0.3, linear=0.25, angular=-0.5,
                    stamp=0.1 * tick, tick=tick)


def scan(tick: int) -> SonarScan:
    return SonarScan(ranges=[0.5 + 0.01 * i for i in range(16)], ages=[0.02] * 16,
                     valid=[i != 3 for i in range(16)], max_range=5.0, stamp=0.1 * tick,
                     tick=tick)


def write_ticks(path: Path, n: int) -> list[Tick]:
    blobs = BlobList(blobs=[Blob(colour="box", bearing=0.1, size=0.2, range=1.5)], stamp=0.0)
    written = []
    with RunLogWriter(path) as writer:
        for tick in range(n):
            row = Tick(Stamp(0.1 * tick, tick // 10, 2), odom(tick), scan(tick),
                       blobs if tick % 3 == 0 else None, CmdVel(0.2, -0.1, tick, 0.1 * tick))
            writer.write(row)
            written.append(row)
    return written


def test_rows_come_back_exactly(tmp_path: Path) -> None:
    written = write_ticks(tmp_path / "log.bin", 300)
    rows, report = read_rows(tmp_path / "log.bin")
    assert isinstance(rows[0], Start) and isinstance(rows[-1], End)
    assert rows[1:-1] == written
    assert report.ended and report.problem() == ""


def test_a_damaged_length_loses_only_its_row(tmp_path: Path) -> None:
    path = tmp_path / "log.bin"
    written = write_ticks(path, 200)
    data = bytearray(path.read_bytes())
    start = data.index(MAGIC, len(data) // 2)
    struct.pack_into("<I", data, start + 4, 10_000_000)  # claims 10 MB: past the end
    path.write_bytes(data)
    rows, report = read_rows(path)
    ticks = [row for row in rows if isinstance(row, Tick)]
    assert len(ticks) == len(written) - 1 and report.ended
    assert report.damaged_at == [start] and report.truncated_bytes == 0


def test_a_scan_serving_several_ticks_is_logged_once(tmp_path: Path) -> None:
    path = tmp_path / "log.bin"
    same = scan(0)
    with RunLogWriter(path) as writer:
        recorder = RunRecorder(writer, np.zeros((432, 2)), mount_radius=0.18, camera_fov=1.0)
        for tick in range(3):
            recorder.tick(Stamp(0.1 * tick, 0, 0), odom(tick), same, None, None)
    ticks = [row for row in read_rows(path)[0] if isinstance(row, Tick)]
    assert [row.scan for row in ticks] == [same, None, None]


def test_a_full_disk_ends_the_log_not_the_run(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING), RunLogWriter("/dev/full") as writer:
        for tick in range(5):
            writer.write(Tick(Stamp(0.1 * tick, 0, 0), odom(tick), None, None, None))
        writer.flush()
    assert "cannot write" in caplog.text and caplog.text.count("cannot write") == 1


def test_an_unwritable_log_is_off_with_a_warning(tmp_path: Path,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    args = argparse.Namespace(runlog=str(blocker / "log.bin"))  # a file where a folder must be
    with caplog.at_level(logging.WARNING), from_arguments(args) as writer:
        assert writer is None
    assert "run log is off" in caplog.text
    with from_arguments(argparse.Namespace(runlog="")) as writer:
        assert writer is None


def test_a_restarted_writer_appends_a_session(tmp_path: Path) -> None:
    path = tmp_path / "log.bin"
    first = write_ticks(path, 20)
    data = path.read_bytes()
    path.write_bytes(data[:-60])  # the first session crashed mid-row
    second = write_ticks(path, 10)
    rows, report = read_rows(path)
    ticks = [row for row in rows if isinstance(row, Tick)]
    kept = len(ticks) - len(second)
    assert ticks == first[:kept] + second and len(first) - 2 <= kept < len(first)
    assert report.damaged_at  # the crashed session's last row
    assert sum(isinstance(row, Start) for row in rows) == 2 and report.ended
