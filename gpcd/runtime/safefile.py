"""Files in folders another account can write: opened without following a symbolic link, created
exclusively, refused when another user owns them — for root too.

Under systemd the runtime, state and logs directories belong to the service user, so a link
planted there by that account must not turn a ``gpcd start`` run by root into a write (or a
read) of root's files elsewhere. Every function raises :class:`OSError` naming the path.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

_NOFOLLOW = os.O_NOFOLLOW | os.O_CLOEXEC


def _check(fd: int, path: Path) -> int:
    """``fd`` if it is a regular file of ours; else closed, and an OSError."""
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise OSError(errno.EINVAL, "not a regular file", str(path))
    if st.st_uid != os.geteuid():
        os.close(fd)
        raise OSError(errno.EPERM, f"owned by uid {st.st_uid}, not by us (uid {os.geteuid()})",
                      str(path))
    return fd


def _open(path: Path, flags: int, mode: int = 0o644) -> int:
    try:
        return os.open(path, flags | _NOFOLLOW, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OSError(errno.ELOOP, "a symbolic link, not followed", str(path)) from None
        raise


def open_existing(path: Path, flags: int = os.O_RDONLY) -> int:
    """Open ``path`` (no ``O_CREAT``), which must be a regular file of ours, not a link."""
    return _check(_open(path, flags), path)


def create(path: Path, mode: int = 0o644) -> int:
    """Create ``path`` for writing; fails if anything, a dangling link included, is there."""
    return _open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)


def recreate(path: Path, mode: int = 0o644) -> int:
    """A new, empty ``path`` for writing, in place of whatever was there: a link is removed,
    never followed, and a hard link to another file is not truncated."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    return create(path, mode)


def open_or_create(path: Path, flags: int, mode: int = 0o644) -> int:
    """Open ``path`` with ``flags``, creating it exclusively when absent; an existing one must be
    a regular file of ours (for a file whose identity matters, as a pid file's lock does)."""
    for _ in range(3):  # it may vanish (a daemon ending) between the two opens: try again
        try:
            return _open(path, flags | os.O_CREAT | os.O_EXCL, mode)
        except FileExistsError:
            pass
        try:
            return open_existing(path, flags)
        except FileNotFoundError:
            continue
    return open_existing(path, flags)


def check_folder(folder: Path) -> None:
    """``folder`` must be a directory we own (root included): another account's folder could
    hold links and spoofed files."""
    st = os.stat(folder)
    if not stat.S_ISDIR(st.st_mode):
        raise OSError(errno.ENOTDIR, "not a directory", str(folder))
    if st.st_uid != os.geteuid():
        raise OSError(errno.EPERM, f"belongs to uid {st.st_uid}, not to us (uid {os.geteuid()})",
                      str(folder))
