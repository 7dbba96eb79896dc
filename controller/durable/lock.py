"""One writer per state directory: an OS lock on ``<dir>/writer.lock`` naming its holder.

The lock is ``flock(LOCK_EX | LOCK_NB)`` on a file that is never deleted: the kernel drops it
when the holder's last descriptor closes, which a SIGKILL or a power cut does too, so a dead
holder never leaves a stale lock behind. The holder writes who it is into the file (pid,
command, start time); a second opener is refused at once with a :class:`StateLocked` naming
it. The text in the file is only a label: whether the lock is held is the kernel's answer.

A launcher may take the lock itself and hand it to a child it starts (``sspql sim`` does, so
its controller child writes under the lock the launcher already holds and nothing of the
first run is touched by a second launcher): :func:`inherit_env` gives the child's environment
and its ``pass_fds``; the child's :class:`DirectoryLock` then takes over the inherited
descriptor when it refers to the same lock file (checked by device and inode).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import shlex
import sys
from pathlib import Path

from controller.durable.errors import StateError, StateLocked

LOCK_NAME = "writer.lock"
"""The lock file's name inside a locked directory."""

INHERITED_ENV = "SSPQL_STATE_LOCK_FD"
"""Environment variable naming the descriptor of a lock a parent process hands down."""


def _command() -> str:
    """This process's command line as the user typed it (``sspql ...`` for our entry point)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    program = "sspql" if spec is not None and spec.name == "sspql.cli" else Path(sys.argv[0]).name
    text = shlex.join([program, *sys.argv[1:]])
    return text if len(text) <= 200 else text[:197] + "..."


def holder(path: Path) -> str:
    """Who the lock file at ``path`` says holds it ("an unknown process" if it says nothing
    readable); opens the file read-only and never creates it."""
    try:
        identity = json.loads(path.read_text())
        return (f"pid {int(identity['pid'])} ({identity['command']}) since "
                f"{identity['since']}")
    except (OSError, ValueError, KeyError, TypeError):
        return "an unknown process"


def _same_file(fd: int, path: Path) -> bool:
    try:
        mine, theirs = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (mine.st_dev, mine.st_ino) == (theirs.st_dev, theirs.st_ino)


class DirectoryLock:
    """The exclusive writer lock of one directory, held from construction to :meth:`close`."""

    def __init__(self, directory: Path | str) -> None:
        """Take the lock of ``directory`` (created if missing) or raise :class:`StateLocked`
        naming the holder; :class:`StateError` if the lock file cannot be made."""
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        inherited = self._inherited()
        if inherited is not None:
            self.fd = inherited
            return
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as error:
            raise StateError(f"{self.path}: cannot open the writer lock "
                             f"({error.strerror or error})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            raise StateLocked(
                f"{self.directory} is in use by {holder(self.path)}: one writer per state "
                f"directory; stop that process or choose another directory"
            ) from None
        except BaseException:
            os.close(self.fd)
            raise
        identity = {"pid": os.getpid(), "command": _command(),
                    "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, (json.dumps(identity) + "\n").encode(), 0)

    def _inherited(self) -> int | None:
        """The descriptor a parent handed down for this very lock file, if any: it already
        holds the lock (``flock`` belongs to the open file, which parent and child share)."""
        text = os.environ.get(INHERITED_ENV, "")
        if not text.isdigit() or not _same_file(int(text), self.path):
            return None
        fd = os.dup(int(text))
        os.set_inheritable(fd, False)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # ours already: a no-op that proves it
        except OSError:
            os.close(fd)
            return None
        return fd

    def inherit_env(self) -> tuple[dict[str, str], tuple[int, ...]]:
        """The environment additions and ``pass_fds`` that hand this lock to a child process."""
        return {INHERITED_ENV: str(self.fd)}, (self.fd,)

    def close(self) -> None:
        """Release the lock (closing the descriptor; a child handed the lock keeps it until
        it closes its own). Idempotent."""
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> DirectoryLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
