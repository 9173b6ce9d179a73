"""One daemon per runtime directory: a pid file held under an exclusive ``flock``.

The lock, not the file's existence, says a daemon runs: a pid file left by a killed daemon is
stale (nobody holds its lock) and is taken over.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from gpcd.errors import GpcdError
from gpcd.runtime import safefile


class AlreadyRunning(GpcdError):
    """The runtime directory is not ours to take: another daemon holds it, or another user
    owns it."""


class PidFile:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None

    def acquire(self) -> None:
        folder = self.path.parent
        folder.mkdir(mode=0o750, parents=True, exist_ok=True)
        owner = folder.stat().st_uid
        if owner != os.geteuid():
            # another user's folder (a predictable /tmp path, the service user's /run/gpcd
            # when root starts by hand) could spoof our socket or plant links: root included
            raise AlreadyRunning(f"runtime directory {folder} belongs to uid {owner}, not to us")
        try:
            fd = safefile.open_or_create(self.path, os.O_RDWR, 0o644)
        except OSError as exc:
            raise AlreadyRunning(f"pid file {self.path}: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            other = read_pid(self.path)
            raise AlreadyRunning(
                f"another gpcd (pid {other}) is running on {self.path.parent}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self._fd)
        self._fd = None


def read_pid(path: Path) -> int | None:
    """The pid in ``path``; never read through a link (another user's daemon's file is fine:
    it is only parsed as a number)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        return int(os.read(fd, 32).strip())
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)


def holder(path: Path) -> int | None:
    """The pid of the daemon holding ``path``'s lock, or None if no daemon holds it."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return read_pid(path) or -1
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)
