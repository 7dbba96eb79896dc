"""``sspql bench viewer``: what a person sees in ``sspql view --web``, as screenshots.

Starts ``sspql view RUN --web`` as a user would, opens the link it prints in headless
Chromium (:mod:`bench.chromium`) and takes a screenshot every ``--interval`` seconds until
the page settles (the viewer app has started and two screenshots in a row differ in less
than ``SETTLED_FRACTION`` of their pixels: the recording has loaded) or ``--wait`` seconds
pass. The last one is ``DIR/viewer.png``. Then it stops the viewer with SIGTERM and checks
that the viewer's ports are free again. Figures (load time, recording size, exit code) go
to ``DIR/viewer.json``.

Without ``--recording`` it first makes one: ``sspql sim --episodes 2 --seed 0 --out DIR/run
--rerun file``. Skipped, with one line, where Chromium is not installed
(``apt-get install -y chromium``). Loading a 14 MB recording takes Chromium's software
rasterizer a few minutes on two cores.
"""

from __future__ import annotations

import argparse
import json
import re
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from bench.chromium import BrowserError, Chromium, find_chromium, save
from runtime.recording.view import recording_files
from runtime.recording.viewer import Stopped, exit_code, port_free, stop_signals

SETTLED_FRACTION = 0.002
"""Fraction of pixels two screenshots may differ in and still count as the same picture
(the viewer's latency read-out and blinking cursor change a few)."""

URL_TIMEOUT_S = 60.0
"""Longest wait for ``sspql view`` to print its link."""

STOP_TIMEOUT_S = 15.0
"""Longest wait for ``sspql view`` to exit after SIGTERM."""

STARTED = "typeof window._handle !== 'undefined'"
"""True in the page once the viewer app has started (its page sets ``window._handle``): before,
an unchanging picture is the loading screen."""

URL = re.compile(r"http://127\.0\.0\.1:(\d+)/\?url=\S*%3A(\d+)%2Fproxy")
"""The link ``sspql view --web`` prints, with its web and gRPC ports."""


@dataclass
class ViewerBench:
    """What one look at the web viewer found."""

    recording: list[str]
    recording_bytes: int
    url: str
    url_after_s: float
    settled: bool
    settled_after_s: float
    screenshots: int
    screenshot: str
    stop_exit_code: int | None
    ports_free_after_stop: bool


def make_recording(out: Path, episodes: int, seed: int) -> Path:
    """Record a short ``sspql sim`` run into ``out`` (its progress shows as it goes)."""
    print(f"recording {episodes} episodes into {out} (sspql sim) ...", flush=True)
    subprocess.run(  # noqa: S603 - our own entry point
        [sys.executable, "-m", "sspql.cli", "sim", "--episodes", str(episodes),
         "--seed", str(seed), "--out", str(out), "--rerun", "file"],
        check=True,
    )
    return out


def start_viewer(run: Path) -> tuple[subprocess.Popen[str], str, float]:
    """``sspql view RUN --web``, the link it printed and how long (s) that took."""
    started = time.monotonic()
    view = subprocess.Popen(  # noqa: S603 - our own entry point
        [sys.executable, "-m", "sspql.cli", "view", str(run), "--web"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert view.stdout is not None
    with selectors.DefaultSelector() as selector:
        selector.register(view.stdout, selectors.EVENT_READ)
        while time.monotonic() - started < URL_TIMEOUT_S:
            if not selector.select(timeout=1.0):
                continue
            line = view.stdout.readline()
            if not line:
                break
            found = URL.search(line)
            if found:
                return view, found.group(0), time.monotonic() - started
    stop(view)
    raise RuntimeError("sspql view --web printed no link")


def stop(view: subprocess.Popen[str]) -> int | None:
    """SIGTERM ``sspql view`` as a service manager would; its exit code (None: it hung)."""
    view.send_signal(signal.SIGTERM)
    try:
        return view.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        view.kill()
        view.wait()
        return None


def changed_fraction(first: bytes, second: bytes) -> float:
    """Fraction of pixels that differ between two PNG screenshots (1.0: different sizes)."""
    a, b = (cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
            for png in (first, second))
    if a is None or b is None or a.shape != b.shape:
        return 1.0
    return float(np.count_nonzero(a != b)) / a.size


def look(browser: Chromium, url: str, *, wait: float, interval: float, latest: Path
         ) -> tuple[bytes, bool, float, int]:
    """Open ``url`` and screenshot until the page settles or ``wait`` s pass (each one is
    also written to ``latest``, to watch the progress): the last screenshot, whether it
    settled, after how long (s), and how many were taken."""
    started = time.monotonic()
    browser.open(url)
    previous, shots = b"", 0
    while True:
        time.sleep(interval)
        # a page busy loading draws its next frame late: wait for it as long as --wait allows
        png = browser.screenshot(timeout=max(wait - (time.monotonic() - started), interval))
        save(png, latest)
        shots += 1
        elapsed = time.monotonic() - started
        change = changed_fraction(previous, png) if previous else 1.0
        settled = change < SETTLED_FRACTION and bool(browser.evaluate(STARTED))
        print(f"  {elapsed:5.0f} s: screenshot {shots}, {100 * change:.2f}% of pixels changed",
              flush=True)
        if settled or elapsed >= wait:
            return png, settled, elapsed, shots
        previous = png


def measure(run: Path, out: Path, executable: str, *, wait: float, interval: float,
            size: tuple[int, int]) -> ViewerBench:
    """Serve ``run``'s recording, look at it in Chromium, stop the viewer; the figures."""
    files = recording_files(run)
    if not files:
        raise FileNotFoundError(f"no Rerun recording in {run}")
    view, url, url_after = start_viewer(run)
    try:
        print(f"viewer link after {url_after:.1f} s: {url}", flush=True)
        with Chromium(executable, width=size[0], height=size[1]) as browser:
            png, settled, settled_after, shots = look(browser, url, wait=wait, interval=interval,
                                                      latest=out / "viewer-latest.png")
    finally:
        code = stop(view)
    found = URL.search(url)
    assert found is not None
    ports = (int(found.group(1)), int(found.group(2)))
    return ViewerBench(
        recording=[str(f) for f in files],
        recording_bytes=sum(f.stat().st_size for f in files),
        url=url,
        url_after_s=round(url_after, 2),
        settled=settled,
        settled_after_s=round(settled_after, 1),
        screenshots=shots,
        screenshot=str(save(png, out / "viewer.png")),
        stop_exit_code=code,
        ports_free_after_stop=all(port_free(port) for port in ports),
    )


def _size(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    if not (width.isdigit() and height.isdigit()) or min(int(width), int(height)) < 200:
        raise argparse.ArgumentTypeError(f"not a window size like 1920x1080: {text!r}")
    return int(width), int(height)


def main(argv: list[str]) -> int:
    """Print the figures, write ``DIR/viewer.png`` and ``DIR/viewer.json``; exit 1 when the
    page never settled or the viewer did not stop cleanly."""
    parser = argparse.ArgumentParser(prog="sspql bench viewer", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--recording", type=Path, default=None,
                        help="a run's output directory or an .rrd file (default: record one)")
    parser.add_argument("--episodes", type=int, default=2, help="episodes of the recorded run")
    parser.add_argument("--seed", type=int, default=0, help="seed of the recorded run")
    parser.add_argument("--wait", type=float, default=600.0,
                        help="longest wait (s) for the page to settle")
    parser.add_argument("--interval", type=float, default=15.0,
                        help="seconds between two screenshots")
    parser.add_argument("--size", type=_size, default=(1920, 1080), help="window, WxH pixels")
    args = parser.parse_args(argv)
    if args.episodes < 1 or not args.wait > 0 or not args.interval > 0:
        parser.error("--episodes must be >= 1, --wait and --interval > 0")
    executable = find_chromium()
    if executable is None:
        print("sspql bench viewer: skipped: Chromium is not installed "
              "(apt-get install -y chromium)")
        return 0
    try:
        with stop_signals():  # SIGTERM, like Ctrl-C, closes Chromium and stops the viewer
            args.out.mkdir(parents=True, exist_ok=True)
            run = args.recording or make_recording(args.out / "run", args.episodes, args.seed)
            result = measure(run, args.out, executable, wait=args.wait,
                             interval=args.interval, size=args.size)
    except (OSError, RuntimeError, BrowserError, subprocess.CalledProcessError) as error:
        print(f"sspql bench viewer: {error}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, Stopped) as interrupt:
        print("sspql bench viewer: interrupted; the last screenshot is in "
              f"{args.out / 'viewer-latest.png'}", file=sys.stderr)
        return exit_code(interrupt)
    (args.out / "viewer.json").write_text(json.dumps(asdict(result), indent=2) + "\n")
    state = "settled" if result.settled else "still changing"
    print(f"recording:  {', '.join(result.recording)} ({result.recording_bytes / 2**20:.1f} MiB)")
    print(f"link:       {result.url} (printed after {result.url_after_s:.1f} s)")
    print(f"page:       {state} after {result.settled_after_s:.0f} s, "
          f"{result.screenshots} screenshots")
    print(f"screenshot: {result.screenshot}")
    print(f"SIGTERM:    sspql view exited {result.stop_exit_code}, ports free again: "
          f"{'yes' if result.ports_free_after_stop else 'NO'}")
    clean = result.stop_exit_code == 128 + signal.SIGTERM and result.ports_free_after_stop
    return 0 if result.settled and clean else 1
