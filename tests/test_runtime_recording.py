"""Recording set-up (runtime.recording): sinks, the disabled fallbacks, parts and viewing."""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from support.waiting import wait_for

from runtime.processes import stop_child
from runtime.recording import sinks, stream, view
from runtime.recording.contents import summarise, timeline_values
from runtime.recording.names import APP_ID
from runtime.recording.parts import RunRecording, merge_parts, rerun_cli
from runtime.recording.sinks import Sink, init, new_recording_id, parse_sink, viewer_url
from runtime.recording.stream import Recording, Stamp
from runtime.recording.view import main as view_main
from runtime.recording.view import recording_files, viewer_command
from runtime.recording.viewer import WebPorts


def verify(path: Path) -> None:
    """``rerun rrd verify`` accepts the file."""
    tool = rerun_cli()
    assert tool is not None
    result = subprocess.run(
        [tool, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 0, result.stderr


def scalars(rec: Recording, path: str, values: list[float]) -> None:
    """Buffer ``values`` as a scalar series, one row per value, on all three timelines."""
    channel = rec.channel(lambda rows: [(path, rr.Scalars.columns(scalars=np.asarray(rows)))])
    for i, value in enumerate(values):
        channel.append(Stamp(0.1 * i, i, 0), value)


# -- parsing -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("file", Sink("file")),
        ("file:/tmp/x.rrd", Sink("file", "/tmp/x.rrd")),
        ("connect", Sink("connect")),
        ("connect:127.0.0.1:9877", Sink("connect", "127.0.0.1:9877")),
        ("off", Sink("off")),
    ],
)
def test_sinks_parse(text: str, expected: Sink) -> None:
    assert parse_sink(text) == expected


@pytest.mark.parametrize("text", ["spawn", "", "off:now", "FILE"])
def test_bad_sinks_are_refused_by_name(text: str) -> None:
    with pytest.raises(ValueError, match="sink"):
        parse_sink(text)


def test_viewer_addresses() -> None:
    assert viewer_url("9000") == ("rerun+http://127.0.0.1:9000/proxy", "127.0.0.1", 9000)
    assert viewer_url("localhost:9001")[1:] == ("localhost", 9001)
    url = "rerun+http://127.0.0.1:9002/proxy"
    assert viewer_url(url) == (url, "127.0.0.1", 9002)
    with pytest.raises(ValueError, match="port"):
        viewer_url("localhost")


# -- recording to a file -------------------------------------------------------------------------


def test_file_sink_writes_rows_on_every_timeline(tmp_path: Path) -> None:
    rid = new_recording_id()
    with init(APP_ID, rid, "file", out_dir=tmp_path) as rec:
        assert rec.enabled and rec.recording_id == rid
        scalars(rec, "plots/x", [1.0, 2.0, 3.0])
        rec.log("plots/event", Stamp(0.3, 3, 1), lambda: [rr.TextLog("hello")])
        rec.static("walls", rr.LineStrips3D([[(0, 0, 0), (1, 0, 0)]]))
    path = tmp_path / "recording.rrd"
    verify(path)
    contents = summarise(path)
    assert contents["/plots/x"].rows == 3
    assert contents["/plots/x"].timelines == {"sim_time", "step", "episode"}
    assert contents["/walls"].static
    assert timeline_values(path, "/plots/x", "step") == [0, 1, 2]
    # 0.3 s is 300 ms exactly, not 299.999999 (rerun alone would truncate the float)
    assert timeline_values(path, "/plots/event", "sim_time")[0].microseconds == 300_000


def test_every_queued_row_reaches_the_file_when_the_recording_closes(tmp_path: Path) -> None:
    """Rows appended while the sender thread is sending, and rows still queued at close, are
    all in the file: two channels, the sender woken every 7 rows, closed at once after."""
    with init(APP_ID, new_recording_id(), "file", out_dir=tmp_path) as rec:
        rec._flush_rows, rec._flush_seconds = 7, 3600.0  # woken by rows only, mid-appends
        scalars(rec, "plots/a", [float(i) for i in range(1000)])
        scalars(rec, "plots/b", [float(i) for i in range(500)])
        rec.log("plots/last", Stamp(99.0, 0, 0), lambda: [rr.TextLog("queued at close")])
    path = tmp_path / "recording.rrd"
    verify(path)
    contents = summarise(path)
    assert contents["/plots/a"].rows == 1000
    assert contents["/plots/b"].rows == 500
    assert contents["/plots/last"].rows == 1
    assert timeline_values(path, "/plots/a", "step") == list(range(1000))  # in order


def test_sender_thread_shortens_the_gil_switch_interval_while_recording(tmp_path: Path) -> None:
    before = sys.getswitchinterval()
    with init(APP_ID, new_recording_id(), "file", out_dir=tmp_path):
        assert sys.getswitchinterval() == pytest.approx(min(before, stream.SWITCH_INTERVAL_S))
    assert sys.getswitchinterval() == before


def test_a_failing_recorder_stops_recording_not_control(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(rows: list[object]) -> list[tuple[str, object]]:
        raise RuntimeError("a bug in a render function")

    with caplog.at_level(logging.ERROR, logger="runtime.recording"), init(
        APP_ID, new_recording_id(), "file", out_dir=tmp_path
    ) as rec:
        channel = rec.channel(broken)
        channel.append(Stamp(0.0, 0, 0), 1.0)
        rec.flush()
        wait_for(lambda: not rec.enabled, 10.0, "the recording to stop", interval=0.01)
        channel.append(Stamp(0.1, 1, 0), 2.0)  # a no-op now, not an error
    assert "recording stops here, control goes on" in caplog.text
    verify(tmp_path / "recording.rrd")  # closed properly all the same


def test_channel_needs_counters_it_declared(tmp_path: Path) -> None:
    with init(APP_ID, new_recording_id(), "file", out_dir=tmp_path) as rec:
        channel = rec.channel(lambda rows: [], counters=True)
        with pytest.raises(ValueError, match="step and episode"):
            channel.append(Stamp(0.0), 1.0)


def test_file_sink_needs_a_path_or_directory() -> None:
    with pytest.raises(ValueError, match="output directory"):
        init(APP_ID, new_recording_id(), "file")


def test_off_records_nothing_and_needs_no_rerun(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sinks, "_import_rerun", _no_rerun)
    rec = init(APP_ID, new_recording_id(), "off")
    assert not rec.enabled and rec.recording_id is None
    scalars(rec, "plots/x", [1.0])
    rec.flush()
    rec.close()


# -- what must not stop control ------------------------------------------------------------------


def _no_rerun() -> None:
    raise ImportError("No module named 'rerun'")


def test_missing_rerun_warns_and_disables(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(sinks, "_import_rerun", _no_rerun)
    with caplog.at_level(logging.WARNING, logger="runtime.recording"):
        rec = init(APP_ID, new_recording_id(), "file", out_dir=tmp_path)
    assert not rec.enabled
    assert "rerun SDK cannot be imported" in caplog.text
    assert "Control goes on" in caplog.text
    scalars(rec, "plots/x", [1.0, 2.0])  # a no-op, not an error
    assert not (tmp_path / "recording.rrd").exists()


def test_unwritable_output_warns_and_disables(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("a file where the run directory should be")
    with caplog.at_level(logging.WARNING, logger="runtime.recording"):
        rec = init(APP_ID, new_recording_id(), "file", out_dir=blocker / "run")
    assert not rec.enabled
    assert f"cannot write {blocker / 'run' / 'recording.rrd'}" in caplog.text
    scalars(rec, "plots/x", [1.0])


def test_connect_without_viewer_warns_at_once(
    loopback_port: int, caplog: pytest.LogCaptureFixture
) -> None:
    started = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="runtime.recording"):
        rec = init(APP_ID, new_recording_id(), f"connect:127.0.0.1:{loopback_port}")
    assert time.monotonic() - started < 2.0  # rerun's own connect would block for 5 s
    assert not rec.enabled
    assert f"no Rerun viewer listens at 127.0.0.1:{loopback_port}" in caplog.text


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the server writes none
def test_connect_streams_to_a_listening_server(loopback_port: int, tmp_path: Path) -> None:
    """A headless gRPC server (`rerun --serve-grpc --save`, no viewer window) stands in for a
    viewer: what the SDK streams arrives there."""
    tool = rerun_cli()
    assert tool is not None
    saved = tmp_path / "served.rrd"
    server = subprocess.Popen(
        [tool, "--serve-grpc", "--bind", "127.0.0.1", "--port", str(loopback_port),
         "--save", str(saved)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 20.0
        rec = Recording()
        while not rec.enabled and time.monotonic() < deadline:
            logging.disable(logging.WARNING)  # the retries' warnings until it listens
            try:
                rec = init(APP_ID, new_recording_id(), f"connect:{loopback_port}")
            finally:
                logging.disable(logging.NOTSET)
        assert rec.enabled, "the gRPC server never listened"
        with rec:
            scalars(rec, "plots/streamed", [1.0, 2.0, 3.0, 4.0])
        while time.monotonic() < deadline and _rows(saved, "/plots/streamed") < 4:
            time.sleep(0.05)  # the server writes what it received a moment later
        assert _rows(saved, "/plots/streamed") == 4
    finally:
        server.send_signal(signal.SIGINT)
        stop_child(server, 30.0, terminate=False)  # SIGKILL if it has not ended by then


def _rows(path: Path, entity: str) -> int:
    """Rows of ``entity`` in a file the server is still writing (0 while unreadable: rerun's
    reader raises RuntimeError on a message cut off at the end of the file)."""
    try:
        info = summarise(path).get(entity)
    except (OSError, ValueError, RuntimeError):
        return 0
    return info.rows if info else 0


# -- one recording from two processes ------------------------------------------------------------

PART_SCRIPT = """
import sys
import numpy as np
import rerun as rr
from runtime.recording.names import APP_ID
from runtime.recording.stream import Stamp
from runtime.recording.sinks import init
role, rid, path = sys.argv[1:4]
with init(APP_ID, rid, "file:" + path) as rec:
    channel = rec.channel(
        lambda rows: [(f"{role}/x", rr.Scalars.columns(scalars=np.asarray(rows)))],
        counters=False)
    for i in range(50):
        channel.append(Stamp(0.1 * i), float(i))
"""


def test_parts_of_two_processes_merge_into_one_recording(tmp_path: Path) -> None:
    run = RunRecording("file", tmp_path)
    flags = {role: run.arguments(role) for role in ("controller", "sim")}
    assert flags["sim"] == ["--rerun", f"file:{tmp_path / 'recording.sim.rrd'}",
                            "--recording-id", run.recording_id]
    children = [
        subprocess.Popen([sys.executable, "-c", PART_SCRIPT, role, run.recording_id,
                          args[1].removeprefix("file:")])
        for role, args in flags.items()
    ]
    try:
        assert [child.wait(timeout=60) for child in children] == [0, 0]
    finally:
        for child in children:
            child.kill()
            child.wait()
    out = run.finish()
    assert out == tmp_path / "recording.rrd"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recording.rrd"]  # parts merged
    verify(out)
    from rerun.chunk import RrdReader

    stores = RrdReader(str(out)).recordings()
    assert [(s.application_id, s.recording_id) for s in stores] == [(APP_ID, run.recording_id)]
    contents = summarise(out)
    assert contents["/controller/x"].rows == contents["/sim/x"].rows == 50
    assert recording_files(tmp_path) == [out]


def test_run_passes_other_sinks_on(tmp_path: Path) -> None:
    connect = RunRecording("connect:9000", tmp_path, recording_id="r1")
    assert connect.arguments("sim") == ["--rerun", "connect:9000", "--recording-id", "r1"]
    assert connect.finish() is None
    named = RunRecording(f"file:{tmp_path / 'x.rrd'}", tmp_path)
    assert named.arguments("sim")[1] == f"file:{tmp_path / 'x.sim.rrd'}"


def test_merging_nothing_keeps_going(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="runtime.recording"):
        assert not merge_parts([tmp_path / "recording.controller.rrd"], tmp_path / "out.rrd")
    assert "nothing merged" in caplog.text


# -- sspql view ----------------------------------------------------------------------------------


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    with init(APP_ID, new_recording_id(), "file", out_dir=tmp_path) as rec:
        scalars(rec, "plots/x", [1.0, 2.0])
    return tmp_path


def test_view_without_display_says_how(
    run_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(view, "has_display", lambda: False)
    monkeypatch.setattr(view, "run_viewer", _no_viewer)
    assert view_main([str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "No display here" in out and str(run_dir / "recording.rrd") in out
    assert "--web" in out and "--summary" in out


def test_view_with_display_opens_the_recording(
    run_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    commands: list[tuple[list[str], bytes]] = []

    def viewer(command: list[str]) -> int:
        commands.append((command, Path(command[2]).read_bytes()[:4]))  # while it exists
        return 0

    monkeypatch.setattr(view, "has_display", lambda: True)
    monkeypatch.setattr(view, "run_viewer", viewer)
    assert view_main([str(run_dir)]) == 0
    ((native, layout),) = commands
    assert native[1] == str(run_dir / "recording.rrd")
    assert native[2].endswith("layout.rbl") and layout == b"RRF2"  # today's layout, saved
    assert not Path(native[2]).exists()  # and removed when the viewer closed


def test_web_viewer_command_serves_on_both_ports(run_dir: Path) -> None:
    web = viewer_command([run_dir / "recording.rrd"], web=WebPorts(9090, 9877))
    assert web[1:3] == [str(run_dir / "recording.rrd"), "--serve-web"]
    assert web[web.index("--bind") + 1] == "127.0.0.1"
    assert web[web.index("--web-viewer-port") + 1] == "9090"
    assert web[web.index("--port") + 1] == "9877"


@pytest.mark.parametrize("port", ["99999", "-1", "http"])
def test_view_refuses_a_bad_web_port(run_dir: Path, port: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        view_main([str(run_dir), "--web", port])
    assert stop.value.code == 2
    assert "not a port (0-65535)" in capsys.readouterr().err


def test_view_opens_unmerged_parts_together(tmp_path: Path) -> None:
    run = RunRecording("file", tmp_path)
    for role in ("controller", "sim"):
        with init(APP_ID, run.recording_id, run.arguments(role)[1]) as rec:
            scalars(rec, f"{role}/x", [1.0])
    assert [p.name for p in recording_files(tmp_path)] == [
        "recording.controller.rrd",
        "recording.sim.rrd",
    ]


def test_view_summary_and_missing_recording(
    run_dir: Path, tmp_path_factory: pytest.TempPathFactory, capsys: pytest.CaptureFixture[str]
) -> None:
    assert view_main([str(run_dir), "--summary"]) == 0
    assert "/plots/x: 2 rows on episode, sim_time, step" in capsys.readouterr().out
    assert view_main([str(tmp_path_factory.mktemp("empty"))]) == 1
    assert "no Rerun recording" in capsys.readouterr().err


def _no_viewer(command: list[str]) -> int:
    raise AssertionError(f"a test must never start a viewer: {command}")
