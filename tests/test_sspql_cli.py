"""The command line: bad paths and ports are refused before any work in one line naming the
option, runs keep their own numbered folders, and a closed pipe ends output quietly."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from support.processes import ROOT

from bench import compare, drivers, journal, latency, paper, planning, recording_overhead
from controller import cli
from controller.durable import cli as state_cli
from runtime import options
from runtime.recording.view import main as view_main
from runtime.runs import new_run, run_folder, runs
from sim import base_node, inprocess, launch

Main = Callable[[list[str]], int]

OUT_COMMANDS: list[tuple[str, Main, list[str]]] = [
    ("sim", launch.main, ["--out", "{}"]),
    ("sim", launch.main, ["--out", "{ok}", "--state-dir", "{}"]),
    ("inprocess", inprocess.main, ["--out", "{}"]),
    ("bench paper", paper.main, ["--out", "{}"]),
    ("bench compare", compare.main, ["--env", "FrozenLake-v1", "--out", "{}"]),
    ("bench planning", planning.main, ["--out", "{}"]),
    ("bench latency", latency.main, ["--out", "{}"]),
    ("bench recording", recording_overhead.main, ["--out", "{}"]),
    ("bench drivers", drivers.main, ["--out", "{}"]),
    ("bench journal", journal.main, ["--out", "{}"]),
    ("state export", state_cli.main, ["export", "{ok}", "--out", "{}"]),
    ("controller", cli.main, ["--state-dir", "{}"]),
    ("controller", cli.main, ["--result", "{}/result.json"]),
    ("sim-base", base_node.main, ["--result", "{}/result.json"]),
]
"""Every subcommand writing somewhere, with the option that says where ("{}": the bad path,
"{ok}": a good folder)."""


def _bad_paths(tmp_path: Path) -> dict[str, Path]:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    return {
        "a file": blocker,
        "a folder under a file": blocker / "sub" / "dir",
        "an unwritable folder": Path("/proc/self/fdinfo"),  # even root cannot write there
    }


@pytest.mark.parametrize("kind", ["a file", "a folder under a file", "an unwritable folder"])
@pytest.mark.parametrize(("name", "main", "argv"), OUT_COMMANDS,
                         ids=[f"{c[0]} {c[2][-2]}" for c in OUT_COMMANDS])
def test_every_output_option_is_checked_before_any_work(
    name: str, main: Main, argv: list[str], kind: str, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    bad = _bad_paths(tmp_path)[kind]
    good = tmp_path / "good"
    option = argv[next(i for i, a in enumerate(argv) if "{}" in a) - 1]
    args = [a.replace("{ok}", str(good)).replace("{}", str(bad)) for a in argv]
    assert main(args) == options.USAGE_ERROR
    err = capsys.readouterr().err
    assert err.startswith(f"sspql {name}: error: {option} ") and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) in (["a-file"], ["a-file", "good"])
    assert not good.exists() or list(good.iterdir()) == []  # nothing written


@pytest.mark.parametrize("port", ["99999", "-1", "65536"])
def test_sim_refuses_a_port_out_of_range(
    port: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert launch.main(["--out", str(tmp_path / "run"), "--port", port]) == 2
    err = capsys.readouterr().err
    assert err == f"sspql sim: error: --port must be in [0, 65535], got {port}\n"
    assert not (tmp_path / "run").exists()


def test_sim_refuses_a_port_someone_listens_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert launch.main(["--out", str(tmp_path), "--port", str(port)]) == 2
    assert f"--port {port}: cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "message"), [
    (["--seed", "-1"], "--seed must be >= 0, got -1"),
    (["--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["--learner", "bogus"], "--learner: unknown learner 'bogus'; known learners: "),
    (["--scenarios", "a,z"], "--scenarios: unknown scenario 'z' (known: "),
    (["--log-level", "LOUD"], "--log-level: unknown level 'LOUD'"),
    (["--rerun", "tape"], "--rerun: unknown Rerun sink 'tape'"),
])
def test_sim_names_the_option_of_a_bad_value(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # in the parent, before a child starts: not the child's usage text, not internal fields
    assert launch.main(["--out", str(tmp_path / "run"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"sspql sim: error: {message}") and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


def test_run_folders_are_numbered_and_the_latest_is_found(tmp_path: Path) -> None:
    assert run_folder(tmp_path) == tmp_path  # no runs yet: the folder itself (older layout)
    first, second = new_run(tmp_path), new_run(tmp_path)
    assert (first.name, second.name) == ("001", "002")
    (tmp_path / "runs" / "notes").mkdir()  # not a run
    assert runs(tmp_path) == [(1, first), (2, second)]
    assert run_folder(tmp_path) == second and run_folder(tmp_path, 1) == first
    with pytest.raises(ValueError, match=r"no run 7 in .* \(runs: 1, 2\)"):
        run_folder(tmp_path, 7)
    for number in range(3, 1001):  # past three digits the numbers still sort
        (tmp_path / "runs" / f"{number:03d}").mkdir()
    assert new_run(tmp_path).name == "1001" and run_folder(tmp_path).name == "1001"


def test_view_opens_the_latest_run_or_the_one_asked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for _ in range(2):
        (new_run(tmp_path) / "recording.rrd").write_bytes(b"")
    opened: list[list[str]] = []
    monkeypatch.setenv("DISPLAY", ":0")  # as if a window could open
    monkeypatch.setattr("runtime.recording.view.run_viewer", lambda command: opened.append(command)
                        or 0)
    assert view_main([str(tmp_path)]) == 0
    assert view_main([str(tmp_path), "--run", "1"]) == 0
    # the recording, then today's layout beside it (runtime.recording.view.layout_file)
    assert [c[1] for c in opened] == [str(tmp_path / "runs" / "002" / "recording.rrd"),
                                      str(tmp_path / "runs" / "001" / "recording.rrd")]
    assert all(c[2].endswith("layout.rbl") for c in opened)
    assert view_main([str(tmp_path), "--run", "3"]) == 1
    assert "no run 3 in" in capsys.readouterr().err


def test_a_closed_pipe_ends_the_output_quietly() -> None:
    read, write = os.pipe()
    os.close(read)  # the reader is gone before anything is written (as `| head` once done)
    try:
        result = subprocess.run([sys.executable, "-m", "sspql.cli", "bench", "-h"], cwd=ROOT,
                                stdout=write, stderr=subprocess.PIPE, timeout=60, check=False)
    finally:
        os.close(write)
    assert result.returncode == 141, result.stderr.decode()
    assert result.stderr == b""
