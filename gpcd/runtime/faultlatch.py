"""The fault latch on disk: a fault survives a restart until ``gpcd reset``.

A watchdog restart must never re-engage a motor with nobody there, so the daemon writes the
fault's reason to the state directory the moment it latches, and reads it back on start. A run
that ends without its exit path (SIGKILL, a watchdog abort, a power cut) cannot write anything
then, so a marker written at start and removed by a clean exit stands in for it.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from gpcd.runtime import safefile
from gpcd.runtime.paths import FAULT_FILE, RUNNING_FILE

MAX_BYTES = 1 << 16
"""A latch is a short JSON object; more is not read [bytes]."""
UNCLEAN_END = "the previous run ended without a safe stop (killed, a watchdog abort, a power cut)"


def path(state_dir: Path) -> Path:
    return state_dir / FAULT_FILE


def persist(state_dir: Path, reason: str) -> None:
    """Write the latch atomically (temp file, fsync, rename). The temp file is created
    exclusively and never through a link (the state directory is the service user's)."""
    state_dir.mkdir(parents=True, exist_ok=True)
    target = path(state_dir)
    tmp = target.with_suffix(".tmp")
    data = json.dumps({"reason": reason, "time": time.time(), "pid": os.getpid()}).encode()
    fd = safefile.recreate(tmp, 0o644)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)  # a rename replaces a link at ``target``, never follows it
    except BaseException:
        _unlink(tmp)
        raise
    # the rename itself must reach the disk, or a power cut can lose the latch
    dfd = os.open(state_dir, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def _unlink(p: Path) -> bool:
    try:
        p.unlink()
    except FileNotFoundError:
        return False
    return True


def load(state_dir: Path) -> str | None:
    """The persisted reason, or None. An unreadable latch is still a latch: a link, another
    user's file or a non-file is reported as one, and never read."""
    target = path(state_dir)
    try:
        fd = safefile.open_existing(target)
    except FileNotFoundError:
        return None
    except OSError:
        return f"unreadable fault latch {target}"
    try:
        with os.fdopen(fd, "rb") as f:
            data = json.loads(f.read(MAX_BYTES + 1)[:MAX_BYTES].decode("utf-8"))
    except (OSError, ValueError):
        return f"unreadable fault latch {target}"
    reason = data.get("reason") if isinstance(data, dict) else None
    return str(reason) if reason else f"fault latch {target} without a reason"


def clear(state_dir: Path) -> bool:
    """Remove the latch; True if there was one."""
    return _unlink(path(state_dir))


def mark_running(state_dir: Path) -> bool:
    """Write the running marker; True if an earlier run had left one behind (anything at its
    path counts, a link included, which is removed, never written through)."""
    state_dir.mkdir(parents=True, exist_ok=True)
    marker = state_dir / RUNNING_FILE
    left_behind = os.path.lexists(marker)
    fd = safefile.recreate(marker, 0o644)
    try:
        os.write(fd, f"{os.getpid()}\n".encode())
    finally:
        os.close(fd)
    return left_behind


def clear_running(state_dir: Path) -> None:
    """Remove the running marker: the last step of a clean exit."""
    _unlink(state_dir / RUNNING_FILE)
