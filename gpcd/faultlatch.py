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

from gpcd.paths import FAULT_FILE, RUNNING_FILE

UNCLEAN_END = "the previous run ended without a safe stop (killed, a watchdog abort, a power cut)"


def path(state_dir: Path) -> Path:
    return state_dir / FAULT_FILE


def persist(state_dir: Path, reason: str) -> None:
    """Write the latch atomically (temp file, fsync, rename)."""
    state_dir.mkdir(parents=True, exist_ok=True)
    target = path(state_dir)
    tmp = target.with_suffix(".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump({"reason": reason, "time": time.time(), "pid": os.getpid()}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, target)
    # the rename itself must reach the disk, or a power cut can lose the latch
    fd = os.open(state_dir, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def load(state_dir: Path) -> str | None:
    """The persisted reason, or None. An unreadable latch is still a latch."""
    target = path(state_dir)
    try:
        data = json.loads(target.read_text("utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return f"unreadable fault latch {target}"
    reason = data.get("reason") if isinstance(data, dict) else None
    return str(reason) if reason else f"fault latch {target} without a reason"


def clear(state_dir: Path) -> bool:
    """Remove the latch; True if there was one."""
    try:
        path(state_dir).unlink()
    except FileNotFoundError:
        return False
    return True


def mark_running(state_dir: Path) -> bool:
    """Write the running marker; True if an earlier run had left one behind."""
    state_dir.mkdir(parents=True, exist_ok=True)
    marker = state_dir / RUNNING_FILE
    left_behind = marker.exists()
    marker.write_text(f"{os.getpid()}\n")
    return left_behind


def clear_running(state_dir: Path) -> None:
    """Remove the running marker: the last step of a clean exit."""
    try:
        (state_dir / RUNNING_FILE).unlink()
    except FileNotFoundError:
        pass
