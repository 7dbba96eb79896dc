"""``sspql view --web``: the link it prints opens the recording, free ports, a child that ends
with it (SIGTERM, Ctrl-C, SIGKILL), and the default blueprint's views."""

from __future__ import annotations

import os
import re
import selectors
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
from support.processes import ProcessGroup
from support.waiting import wait_for

from controller.recorder import GRAPH_NODE_RADIUS, graph_positions
from controller.task import Discretiser
from runtime.recording.blueprint import TIMELINES, default_blueprint
from runtime.recording.names import APP_ID, SIM_TIME
from runtime.recording.sinks import init, new_recording_id
from runtime.recording.viewer import listening, port_free, source_url, web_url

URL = re.compile(r"http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)%2Fproxy")
DEADLINE_S = 30.0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run folder with a tiny recording."""
    out = tmp_path_factory.mktemp("run")
    with init(APP_ID, new_recording_id(), "file", out_dir=out) as rec:
        rec.static("plots/x", rr.Scalars(1.0))
    return out


class View:
    """A started ``sspql view --web``: its process, the ports it printed, its rerun child."""

    def __init__(self, processes: ProcessGroup, path: Path, *args: str) -> None:
        self.process = processes.start("view", str(path), "--web", *args,
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.line = read_until(self.process, URL)
        found = URL.search(self.line)
        assert found, f"no link in {self.line!r}"
        self.url = found.group(0)
        self.web, self.grpc = int(found.group(1)), int(found.group(2))
        self.child = only_child(self.process.pid)

    def exit(self, signum: int) -> tuple[int, str]:
        """Send ``signum``; the exit code and what it wrote on stderr."""
        self.process.send_signal(signum)
        _, err = self.process.communicate(timeout=DEADLINE_S)
        return self.process.returncode, err.decode()


def read_until(process: subprocess.Popen[bytes], pattern: re.Pattern[str]) -> str:
    """Lines of the process's stdout up to the first that matches (deadline: DEADLINE_S)."""
    assert process.stdout is not None
    seen = ""
    deadline = time.monotonic() + DEADLINE_S
    with selectors.DefaultSelector() as selector:
        selector.register(process.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if selector.select(timeout=deadline - time.monotonic()):
                line = process.stdout.readline().decode()
                if not line:
                    break
                seen += line
                if pattern.search(line):
                    return line
    raise AssertionError(f"no line matching {pattern.pattern} in {seen!r}")


def children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def only_child(pid: int) -> int:
    (child,) = children(pid)
    return child


def gone(pid: int) -> bool:
    """Whether ``pid`` has exited (a zombie nobody reaped yet counts as exited)."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@pytest.fixture
def reap() -> Iterator[list[int]]:
    """Process ids to SIGKILL after the test if still there (a viewer a failed test left)."""
    pids: list[int] = []
    try:
        yield pids
    finally:
        for pid in pids:
            if not gone(pid):
                os.kill(pid, signal.SIGKILL)


# -- the link and the ports ----------------------------------------------------------------------


def test_link_names_the_recording_source() -> None:
    assert web_url(9090, 9876) == (
        "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy")
    assert source_url(9876) == "rerun+http://127.0.0.1:9876/proxy"


def test_printed_link_opens_the_recording_on_a_listening_port(
    processes: ProcessGroup, run_dir: Path, reap: list[int]
) -> None:
    view = View(processes, run_dir)
    reap.append(view.child)
    assert listening(view.grpc)  # the recording's source in ?url= is served
    with urllib.request.urlopen(f"http://127.0.0.1:{view.web}/", timeout=10) as page:
        assert "Rerun" in page.read().decode()
    assert view.exit(signal.SIGTERM)[0] == 128 + signal.SIGTERM


def test_two_viewers_get_different_free_ports(
    processes: ProcessGroup, run_dir: Path, reap: list[int]
) -> None:
    first = View(processes, run_dir)
    second = View(processes, run_dir)
    reap += [first.child, second.child]
    assert len({first.web, first.grpc, second.web, second.grpc}) == 4
    assert all(listening(port) for port in (first.web, first.grpc, second.web, second.grpc))


def test_a_taken_web_port_is_refused_in_one_line(
    processes: ProcessGroup, run_dir: Path, reap: list[int]
) -> None:
    first = View(processes, run_dir)
    reap.append(first.child)
    second = processes.start("view", str(run_dir), "--web", str(first.web),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, err = second.communicate(timeout=DEADLINE_S)
    assert second.returncode == 1
    assert err.decode().strip() == (
        f"sspql view: port {first.web} is in use: name another with --web PORT, or give --web "
        "alone to pick a free one")


# -- the child ends with sspql view --------------------------------------------------------------


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_stopped_viewer_ends_its_child_quietly(
    processes: ProcessGroup, run_dir: Path, reap: list[int], signum: int, code: int
) -> None:
    view = View(processes, run_dir)
    reap.append(view.child)
    returncode, err = view.exit(signum)
    assert returncode == code
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert gone(view.child)
    assert port_free(view.web) and port_free(view.grpc)


def test_a_killed_viewer_takes_its_child_along(
    processes: ProcessGroup, run_dir: Path, reap: list[int]
) -> None:
    view = View(processes, run_dir)
    reap.append(view.child)
    view.process.kill()  # no handler runs: the kernel's parent-death signal ends the child
    view.process.wait(timeout=DEADLINE_S)
    wait_for(lambda: gone(view.child), DEADLINE_S, "the viewer to exit")


def test_the_native_viewer_ends_with_sspql_view_too(reap: list[int]) -> None:
    """``run_viewer`` (no --web) holds its child the same way: SIGTERM ends both."""
    script = ("import sys; from runtime.recording.viewer import supervise; "
              "sys.exit(supervise([sys.executable, '-c', 'import time; time.sleep(600)']))")
    parent = subprocess.Popen([sys.executable, "-c", script], start_new_session=True)
    try:
        wait_for(lambda: children(parent.pid), DEADLINE_S, "the viewer's child")
        child = only_child(parent.pid)
        reap.append(child)
        parent.send_signal(signal.SIGTERM)
        assert parent.wait(timeout=DEADLINE_S) == 128 + signal.SIGTERM
        assert gone(child)
    finally:
        parent.kill()
        parent.wait()


# -- the default blueprint -----------------------------------------------------------------------


def views(container: Any) -> dict[str, Any]:
    """Every view of a blueprint's container tree, by name."""
    found: dict[str, Any] = {}
    for item in container.contents:
        if isinstance(item, rrb.View):
            found[str(item.name)] = item
        else:
            found.update(views(item))
    return found


def boundaries(view: Any) -> dict[str, tuple[str, str]]:
    """The kind (Infinite, CursorRelative, Absolute) of each timeline's visible range ends."""
    ranges = view.properties["VisibleTimeRanges"].ranges.as_arrow_array()
    kinds: dict[str, tuple[str, str]] = {}
    for i, timeline in enumerate(ranges.field("timeline").to_pylist()):
        ends = []
        for side in ("start", "end"):
            union = ranges.field("range").field(side)
            code = union.type_codes[i].as_py()
            ends.append(union.type[union.type.type_codes.index(code)].name)
        kinds[timeline] = (ends[0], ends[1])
    return kinds


def field(view: Any, archetype: str, name: str) -> list[Any]:
    """One field of one of a view's property archetypes, as a list."""
    values: list[Any] = getattr(view.properties[archetype], name).as_arrow_array().to_pylist()
    return values


def test_blueprint_shows_curve_graph_plan_and_values() -> None:
    blueprint = default_blueprint()
    shown = views(blueprint.root_container)
    by_origin = {str(view.origin): view for view in shown.values()}
    curve = by_origin["learning/steps"]
    assert isinstance(curve, rrb.TimeSeriesView)
    assert boundaries(curve) == {t: ("Infinite", "Infinite") for t in TIMELINES}  # whole run
    assert field(curve, "PlotLegend", "visible") == [False]
    graph = by_origin["learning/graph"]  # the learned graph, its grid and the plan on it
    assert isinstance(graph, rrb.Spatial2DView)
    assert str(graph.contents) == "$origin/**"
    task = next(view for view in shown.values() if "plan" in str(view.name).lower()
                and isinstance(view, rrb.Spatial3DView))
    contents: Any = task.contents
    assert "+ learning/plan" in contents
    current = [view for view in shown.values() if "learning/q" in str(view.contents)
               or "learning/vssp" in str(view.contents)]
    assert len(current) == 2
    for view in current:
        assert boundaries(view)[SIM_TIME] == ("CursorRelative", "CursorRelative")


def test_graph_layout_keeps_every_state_apart() -> None:
    """Every one of the 432 states has its own place, further apart than two node radii,
    so nodes never pile up (the task frame's metres would put them within a unit)."""
    positions = graph_positions(Discretiser())
    assert positions.shape == (432, 2)
    distance = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    np.fill_diagonal(distance, np.inf)
    assert distance.min() > 2 * GRAPH_NODE_RADIUS
