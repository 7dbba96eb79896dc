"""``sspql view``: open a run's recording in the Rerun viewer (native, or a web viewer on
loopback), or list what it holds; where no window can open, say what to do instead."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from runtime.recording.contents import summarise
from runtime.recording.names import APP_ID, RECORDING_FILE
from runtime.recording.parts import rerun_cli
from runtime.recording.viewer import LOOPBACK, WebPorts, serve_web, supervise
from runtime.runs import run_folder


def recording_files(path: str | Path) -> list[Path]:
    """The ``.rrd`` files of a run: ``DIR/recording.rrd``, else its unmerged parts
    (``DIR/recording.<role>.rrd``); a file as given."""
    target = Path(path)
    if target.is_file():
        return [target]
    merged = target / RECORDING_FILE
    if merged.is_file():
        return [merged]
    return sorted(target.glob("recording.*.rrd"))


def has_display() -> bool:
    """Whether a native viewer window can open here (Linux needs X11 or Wayland)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(files: Sequence[Path], *, web: WebPorts | None = None) -> list[str]:
    """The ``rerun`` command opening ``files``: natively, or as a web viewer on loopback."""
    tool = rerun_cli() or "rerun"
    command = [tool, *map(str, files)]
    if web is not None:
        command += ["--serve-web", "--bind", LOOPBACK, "--web-viewer-port", str(web.web),
                    "--port", str(web.grpc)]
    return command


def headless_help(files: Sequence[Path]) -> str:
    """What to do where no window can open."""
    names = " ".join(str(f) for f in files)
    return (
        "No display here (DISPLAY and WAYLAND_DISPLAY are unset), so no viewer window opens.\n"
        f"Recording: {names}\n"
        "  - copy it to a machine with a display and run: rerun " + " ".join(f.name for f in files)
        + "  (pip install 'rerun-sdk==0.41.*')\n"
        "  - or list what it holds: sspql view DIR --summary\n"
        "  - or serve a web viewer from here: sspql view DIR --web; it prints the link to open\n"
        "    and the two ports to forward (ssh -L PORT:127.0.0.1:PORT ...) from your machine"
    )


def web_help(ports: WebPorts) -> str:
    """What ``sspql view --web`` prints once the viewer listens: the link that opens the
    recording and how to reach it from another machine."""
    return (
        f"Rerun web viewer: open {ports.url}\n"
        f"  from another machine: ssh -L {ports.web}:{LOOPBACK}:{ports.web} "
        f"-L {ports.grpc}:{LOOPBACK}:{ports.grpc} THIS_HOST, then open the same link\n"
        "  Ctrl-C stops the viewer"
    )


def _port(text: str) -> int:
    """An argparse type: a TCP port, or 0 for a free one."""
    if not text.isdigit() or int(text) > 65535:
        raise argparse.ArgumentTypeError(f"not a port (0-65535): {text!r}")
    return int(text)


def main(argv: list[str]) -> int:
    """``sspql view DIR [--run N]``: open a run's recording in the Rerun viewer."""
    parser = argparse.ArgumentParser(prog="sspql view", description=main.__doc__)
    parser.add_argument(
        "path", help="an output directory (its latest run), a run's folder or an .rrd file"
    )
    parser.add_argument(
        "--run", type=int, metavar="N", default=None, help="open run N of DIR/runs/ instead"
    )
    parser.add_argument(
        "--web", type=_port, nargs="?", const=0, metavar="PORT", default=None,
        help="serve a web viewer on loopback, on PORT (default: a free one), and print its link",
    )
    parser.add_argument(
        "--summary", action="store_true", help="print the entities and timelines, open nothing"
    )
    args = parser.parse_args(argv)
    try:
        folder = run_folder(args.path, args.run)
    except ValueError as error:
        print(f"sspql view: {error}", file=sys.stderr)
        return 1
    files = recording_files(folder)
    if not files:
        print(f"sspql view: no Rerun recording in {folder}", file=sys.stderr)
        return 1
    if args.summary:
        for file in files:
            try:
                entities = summarise(file)
            except RuntimeError as error:  # rerun's reader: not an .rrd, or a damaged one
                print(f"sspql view: cannot read {file}: {error}", file=sys.stderr)
                return 1
            print(f"{file}:")
            for entity, info in entities.items():
                timelines = ", ".join(sorted(info.timelines)) or "-"
                kind = " + static" if info.static else ""
                print(f"  {entity}: {info.rows} rows on {timelines}{kind}")
        return 0
    if args.web is None and not has_display():
        print(headless_help(files))
        return 0
    with tempfile.TemporaryDirectory(prefix="sspql-view-") as scratch:
        opened = [*files, layout_file(Path(scratch))]
        if args.web is not None:
            return serve_web(lambda ports: viewer_command(opened, web=ports), args.web,
                             describe=web_help)
        return run_viewer(viewer_command(opened))


def layout_file(folder: Path) -> Path:
    """Today's default layout as a blueprint file in ``folder``, opened with the recording so
    a recording made before a layout change is shown with the current one too."""
    path = folder / "layout.rbl"
    from runtime.recording.blueprint import default_blueprint  # imports rerun: only here

    default_blueprint().save(APP_ID, path)
    return path


def run_viewer(command: list[str]) -> int:
    """Run the native viewer until it is closed or ``sspql view`` is stopped; its exit code."""
    return supervise(command)
