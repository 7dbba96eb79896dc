"""Installing as a robot owner does: the Python it picks, ``systemd/install.sh`` (its dry run
is the real run's list of commands), the robot running from what it installed, uninstalling.

The end-to-end test installs with ``install.sh --root`` into a temporary tree: the wheel is
built from a copy of the checkout and installed into a fresh venv outside the repository,
the configuration and units are laid out as on the robot, and the hardware-in-the-loop
chain (emulators, the three real drivers, the controller learning its first steps of an
episode, kept in its state directory) runs from that tree, in a working directory outside
the repository, as the units start it (``--config`` only) and stop it (SIGTERM). Only the
dependencies are reused from this test's environment (a ``.pth`` to links to them, without
this project's editable install), so that pip installs the project alone, offline, in
seconds.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import sysconfig
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import pytest
from support.nodes import LEARNING_STEPS, Watch
from support.processes import ROOT
from support.waiting import wait_for

from interfaces.keys import Keys
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.processes import free_port

INSTALL = ROOT / "systemd" / "install.sh"
FIND_PYTHON = ROOT / "systemd" / "find-python.sh"
PYTHON = Path(getattr(sys, "_base_executable", sys.executable))
"""This test's own interpreter (outside its venv): the dependencies reused are built for it."""

DEADLINE_S = 120.0


def _run(*command: str | Path, env: dict[str, str] | None = None,
         cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(part) for part in command], capture_output=True, text=True,  # noqa: S603
                          timeout=DEADLINE_S, env=env, cwd=cwd, check=False)


# -- which Python -----------------------------------------------------------------------------


def _path_with(tmp_path: Path, real: tuple[str, ...], old: tuple[str, ...] = ()) -> str:
    """A PATH of one folder holding Pythons named ``real`` (this interpreter) and ``old``
    (each answering as Python 3.9 does to the version check: exit status 1)."""
    folder = tmp_path / "bin"
    folder.mkdir()
    for name in real:
        (folder / name).symlink_to(PYTHON)
    for name in old:
        (folder / name).write_text("#!/bin/sh\necho 3.9.18\nexit 1\n")
        (folder / name).chmod(0o755)
    return str(folder)


def test_the_first_python_3_11_or_newer_is_taken_and_named(tmp_path: Path) -> None:
    path = _path_with(tmp_path, ("python3.13", "python3.12"), old=("python3",))
    found = _run("/bin/sh", FIND_PYTHON, env={"PATH": path})
    assert found.returncode == 0, found.stderr
    assert found.stdout == f"{path}/python3.12\n"  # 3.12 comes before 3.13; no 3.11 here
    version = ".".join(map(str, sys.version_info[:3]))
    assert found.stderr == f"using {path}/python3.12 (Python {version})\n"
    named = _run("/bin/sh", FIND_PYTHON, f"{path}/python3.13", env={"PATH": path})
    assert named.stdout == f"{path}/python3.13\n"


def test_without_a_python_3_11_make_and_install_say_in_one_line_what_they_need(
    tmp_path: Path,
) -> None:
    path = _path_with(tmp_path, (), old=("python3", "python3.11"))
    need = "no Python >= 3.11 found (tried: python3.11 python3.12 python3.13 python3.14 python3)"
    found = _run("/bin/sh", FIND_PYTHON, env={"PATH": path})
    assert found.returncode == 1 and found.stdout == ""
    assert found.stderr.startswith(need) and found.stderr.count("\n") == 1
    make = shutil.which("make")
    if make is not None:  # make's own line about the failed recipe follows ours
        venv = tmp_path / "venv"
        made = _run(make, "-C", ROOT, f"VENV={venv}", f"{venv}/.installed",
                    env={"PATH": path})
        assert made.returncode != 0 and need in made.stderr and not venv.exists()
    installed = _run("bash", INSTALL, "--dry-run", "--python", f"{path}/python3")
    assert installed.returncode == 1 and installed.stdout == "", installed.stdout
    assert installed.stderr == (f"no Python >= 3.11 found (tried: {path}/python3): install "
                                "one, or name it (make PYTHON=/path/to/python3.X, install.sh "
                                "--python /path/to/python3.X)\n")


# -- install.sh: options, the dry run -------------------------------------------------------


def test_install_script_dry_run_prints_every_step_and_changes_nothing(tmp_path: Path) -> None:
    prefix, etc, units = tmp_path / "opt", tmp_path / "etc", tmp_path / "units"
    result = _run("bash", INSTALL, "--dry-run", "--python", PYTHON, "--prefix", prefix,
                  "--config-dir", etc, "--unit-dir", units)
    assert result.returncode == 0, result.stderr
    assert result.stderr.startswith(f"using {PYTHON} (Python ")  # which Python, in one line
    out = result.stdout
    for expected in (
        f"{PYTHON} -m venv {prefix}/venv",
        f"{prefix}/venv/bin/python -m pip install --quiet {ROOT}",
        f"{etc}/robot.toml",
        f"-m 0600 {ROOT}/config/zenoh/credentials.example.txt {etc}/zenoh/credentials.txt",
        f"{units}/sspql-controller.service",
        f"{units}/sspql-driver@.service",
        f"{units}/sspql-driver@sonar.service.d/devices.conf",
        f"sed -i -e s#/opt/sspql#{prefix}#g -e s#/etc/sspql#{etc}#g",
        "systemctl daemon-reload",
        f"{prefix}/venv/bin/sspql config check {etc}/robot.toml",
    ):
        assert expected in out, expected
    assert not any(path.exists() for path in (prefix, etc, units))
    removal = _run("bash", INSTALL, "--dry-run", "--uninstall", "--prefix", prefix,
                   "--config-dir", etc, "--unit-dir", units)
    assert removal.returncode == 0, removal.stderr
    assert "systemctl disable --now sspql.target sspql-controller.service" in removal.stdout
    assert "keeping the learned state in /var/lib/sspql (--purge removes it)" in removal.stdout
    for arguments, message in ((["--bogus"], "unknown option --bogus"),
                               (["--purge"], "--purge goes with --uninstall")):
        bad = _run("bash", INSTALL, *arguments)
        assert bad.returncode == 2 and message in bad.stderr


# -- the robot runs what the installer installs ---------------------------------------------


def _copy_checkout(target: Path) -> Path:
    """What a source tarball holds: the tree without venvs, runs, caches and build output
    (the build then writes into the copy, not into the repository)."""
    shutil.copytree(ROOT, target, ignore=shutil.ignore_patterns(
        ".venv", "runs", "build", "dist", "*.egg-info", ".git", "__pycache__", ".*_cache",
        ".hypothesis"))
    return target


def _fresh_venv(venv: Path, links: Path) -> None:
    """A venv without pip whose only extra is a ``.pth`` to ``links``: every distribution of
    this test's environment except this project (so pip installs the wheel alone)."""
    links.mkdir()
    site = Path(sysconfig.get_paths()["purelib"])
    for entry in site.iterdir():
        if not entry.name.startswith(("sspql_robot", "__editable__")):
            (links / entry.name).symlink_to(entry)
    made = _run(PYTHON, "-m", "venv", "--without-pip", venv)
    assert made.returncode == 0, made.stderr
    (next(venv.glob("lib/python3.*/site-packages")) / "dependencies.pth").write_text(f"{links}\n")


def _environment() -> dict[str, str]:
    """This environment without anything pointing into the repository; pip offline, the
    project only, built with the setuptools at hand (PIP_NO_BUILD_ISOLATION=0 is pip's
    spelling of --no-build-isolation)."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("PYTHON")}
    return env | {"PYTHONUNBUFFERED": "1", "PIP_NO_INDEX": "1", "PIP_NO_DEPS": "1",
                  "PIP_NO_BUILD_ISOLATION": "0", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}


def _tree(root: Path) -> list[str]:
    return sorted(str(path.relative_to(root)) for path in root.rglob("*"))


def _commands(output: str) -> list[str]:
    """The commands install.sh printed (every line that is not a comment)."""
    return [line for line in output.splitlines() if line and not line.startswith("#")]


class Installed:
    """The installed ``sspql`` started as the units start it; every process is ended."""

    def __init__(self, sspql: Path, cwd: Path, env: dict[str, str]) -> None:
        self.sspql, self.cwd, self.env = sspql, cwd, env
        self.children: dict[str, subprocess.Popen[bytes]] = {}
        self.logs: dict[str, IO[bytes]] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        log = self.logs[name] = open(self.cwd / f"{name}.log", "wb")  # noqa: SIM115 - stop_all
        child = subprocess.Popen([str(self.sspql), *args], cwd=self.cwd, env=self.env,  # noqa: S603
                                 stdout=log, stderr=log, start_new_session=True)
        self.children[name] = child
        return child

    def stop(self, name: str) -> int:
        """SIGTERM (as systemd stops a unit), SIGKILL after 10 s; the exit status."""
        child = self.children[name]
        if child.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.pid, signal.SIGTERM)
            try:
                return child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)
        return child.wait(timeout=10)

    def stop_all(self) -> None:
        for name in reversed(self.children):
            self.stop(name)
        for log in self.logs.values():
            log.close()

    def log(self, name: str) -> str:
        self.logs[name].flush()
        return (self.cwd / f"{name}.log").read_text(errors="replace")

    def tails(self) -> str:
        return "\n".join(f"--- {name}\n" + "\n".join(self.log(name).splitlines()[-15:])
                         for name in self.children)


@contextlib.contextmanager
def _installed(sspql: Path, cwd: Path, env: dict[str, str]) -> Iterator[Installed]:
    nodes = Installed(sspql, cwd, env)
    try:
        yield nodes
    finally:
        nodes.stop_all()


def _hil_deployment(template: Path, target: Path, devices: Path, state: Path,
                    observer: str) -> Path:
    """config/hil.toml as an operator would put it beside the installed robot.toml: devices
    in ``devices``, the learned state where the robot keeps it, the controller listening on a
    free port, every node also connecting to the test's ``observer``. The heartbeat watchdog
    gets 2 s instead of 0.35: on a test machine starved of CPU a late heartbeat would latch
    the base until an operator's e-stop release (tests/test_drivers_can.py tests the
    watchdog; this test is about what the installer installs)."""
    hub = loopback(free_port())
    changes = {
        'dir = "../runs/hil/state"': f'dir = "{state}"',
        "../runs/hil/": f"{devices}/",
        'listen = ["tcp/127.0.0.1:7448"]': f'listen = ["{hub}"]\nconnect = ["{observer}"]',
        'connect = ["tcp/127.0.0.1:7448"]': f'connect = ["{hub}", "{observer}"]',
        "heartbeat_timeout = 0.35 ": "heartbeat_timeout = 2.0 ",
    }
    text = template.read_text()
    for old, new in changes.items():
        assert old in text, old
        text = text.replace(old, new)
    target.write_text(text)
    return target


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_robot_runs_what_the_installer_installs(tmp_path: Path) -> None:
    source = _copy_checkout(tmp_path / "checkout")
    root, work = tmp_path / "root", tmp_path / "work"
    work.mkdir()
    venv, etc = root / "opt" / "sspql" / "venv", root / "etc" / "sspql"
    _fresh_venv(venv, tmp_path / "dependencies")
    env = _environment()
    install = ["bash", source / "systemd" / "install.sh", "--root", root, "--python", PYTHON]

    # the dry run is the list of what the real run does, and changes nothing
    before = _tree(root)
    planned = _run(*install, "--dry-run", env=env, cwd=work)
    assert planned.returncode == 0 and _tree(root) == before, planned.stderr
    done = _run(*install, env=env, cwd=work)
    assert done.returncode == 0, done.stdout + done.stderr
    assert _commands(planned.stdout) == [line for line in _commands(done.stdout)
                                         if not line.startswith(f"{etc}/robot.toml: OK")]
    assert f"{etc}/robot.toml: OK (robot 'robot1'" in done.stdout
    assert (etc / "robot.toml").read_bytes() == (source / "config" / "robot.toml").read_bytes()
    assert stat.S_IMODE((etc / "zenoh" / "credentials.txt").stat().st_mode) == 0o600
    assert (root / "etc/systemd/system/sspql-driver@can-base.service.d/devices.conf").is_file()
    python = venv / "bin" / "python"
    where = _run(python, "-c", "import drivers.odrive as o; print(o.__file__, o.DEFAULT_DBC)",
                 env=env, cwd=work)
    module, dbc = where.stdout.split()
    assert module.startswith(f"{venv}/lib/") and dbc.startswith(f"{venv}/lib/"), where.stdout
    site = Path(module).parent.parent
    assert not [file for file in _data_files(source) if not (site / file).is_file()]

    # the hardware-in-the-loop chain, from the installed tree
    state, devices = root / "var" / "lib" / "sspql", tmp_path / "devices"
    devices.mkdir()
    observer = loopback(free_port())
    config = str(_hil_deployment(source / "config" / "hil.toml", etc / "hil.toml", devices,
                                 state, observer))
    watch, keys = Watch(), Keys("hil")
    with open_session(ZenohConfig(listen=[observer])) as session, \
            _installed(venv / "bin" / "sspql", work, env) as nodes:
        subscribers = [session.declare_subscriber(keys.sim_truth, watch.on_truth),
                       session.declare_subscriber(keys.controller_state, watch.on_state)]
        nodes.start("hil-world", "emulator", "hil-world", "--config", config, "--ports-file",
                    str(devices / "ports.json"))
        wait_for((devices / "ports.json").exists, 30.0, nodes.tails, interval=0.1)
        for node in ("can-base", "sonar", "camera", "controller"):
            command = ("driver", node) if node != "controller" else ("controller",)
            nodes.start(node, *command, "--config", config)
        wait_for(lambda: watch.moved() > 0.1 and watch.steps() >= LEARNING_STEPS, DEADLINE_S,
                 lambda: f"learning: moved {watch.moved():.2f} m, {watch.steps()} steps\n"
                 f"{nodes.tails()}", interval=0.1)
        for node in ("controller", "can-base", "sonar", "camera"):  # as systemd stops them
            assert nodes.stop(node) == 0, nodes.tails()
            assert "Traceback" not in nodes.log(node), nodes.log(node)
        for driver in ("can-base", "sonar", "camera"):
            assert "inactive -> active" in nodes.log(driver)
        for subscriber in subscribers:
            subscriber.undeclare()
    shown = _run(venv / "bin" / "sspql", "state", "show", state, env=env, cwd=work)
    rows = re.search(r"approach: learner 'sspql'.*\n  journal: (\d+) rows", shown.stdout)
    assert rows is not None and int(rows.group(1)) >= LEARNING_STEPS, shown.stdout

    # uninstalling removes what was installed, keeps edited files and the learned state
    with (etc / "robot.toml").open("a") as edited:
        edited.write("# edited on the robot\n")
    uninstall = [*install, "--uninstall"]
    planned = _run(*uninstall, "--dry-run", env=env, cwd=work)
    removed = _run(*uninstall, env=env, cwd=work)
    assert removed.returncode == 0, removed.stdout + removed.stderr
    assert _commands(planned.stdout) == _commands(removed.stdout)
    assert f"# keeping edited {etc}/robot.toml (--purge removes it)" in removed.stdout
    assert _tree(root) == sorted(["etc", "etc/sspql", "etc/sspql/hil.toml",
                                  "etc/sspql/robot.toml", "etc/systemd", "etc/systemd/system",
                                  "opt", "var", "var/lib", *_tree_of(state, root)])
    assert (state / "approach").is_dir()
    purged = _run(*uninstall, "--purge", env=env, cwd=work)
    assert purged.returncode == 0, purged.stderr
    assert not state.exists() and not (etc / "robot.toml").exists()
    assert (etc / "hil.toml").exists()  # not the installer's: never touched


def _data_files(source: Path) -> list[Path]:
    """Every file of the packages that is not Python or documentation (Markdown, the
    report's figures): what a node may read at run time, so the wheel must hold it."""
    packages = ("interfaces", "runtime", "controller", "drivers", "sim", "bench", "sspql")
    return [path.relative_to(source) for package in packages
            for path in (source / package).rglob("*")
            if path.is_file() and "__pycache__" not in path.parts
            and path.suffix not in (".py", ".md", ".png")]


def _tree_of(folder: Path, root: Path) -> list[str]:
    """``folder`` and everything in it, relative to ``root``."""
    return [str(folder.relative_to(root)), *(f"{folder.relative_to(root)}/{entry}"
                                             for entry in _tree(folder))]
