"""Where the daemon keeps its pid file and socket (runtime) and its fault latch (state)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # gpcd.config imports the numerics (scipy): a control command needs none
    from gpcd.config import RuntimeConfig

PID_FILE = "gpcd.pid"
SOCKET_FILE = "control.sock"
FAULT_FILE = "fault.json"
RUNNING_FILE = "running"
SYSTEM_RUNTIME_DIR = Path("/run/gpcd")
"""The system service's runtime directory (systemd's ``RuntimeDirectory=gpcd``)."""


def runtime_dir(cfg: RuntimeConfig, environ: Mapping[str, str] = os.environ) -> Path:
    """``runtime.runtime_dir``, else ``$RUNTIME_DIRECTORY`` (systemd), else /run/gpcd as root,
    else ``$XDG_RUNTIME_DIR/gpcd`` (else /tmp/gpcd-UID)."""
    if cfg.runtime_dir:
        return Path(cfg.runtime_dir)
    if environ.get("RUNTIME_DIRECTORY"):
        return Path(environ["RUNTIME_DIRECTORY"].split(":")[0])
    if os.geteuid() == 0:
        return Path("/run/gpcd")
    if environ.get("XDG_RUNTIME_DIR"):
        return Path(environ["XDG_RUNTIME_DIR"]) / "gpcd"
    return Path(f"/tmp/gpcd-{os.geteuid()}")


def control_dir(cfg: RuntimeConfig, environ: Mapping[str, str] = os.environ) -> Path:
    """Where a command looks for the daemon: :func:`runtime_dir`, except that a non-root
    operator whose own default directory has no control socket is pointed at the system
    service's (:data:`SYSTEM_RUNTIME_DIR`) when that exists.

    A config naming ``runtime.runtime_dir``, or ``$RUNTIME_DIRECTORY``, is taken as it is.
    Whether the system directory can be entered is not checked here: a user outside the
    service's group is then told "permission denied", not "no daemon".
    """
    own = runtime_dir(cfg, environ)
    if cfg.runtime_dir or environ.get("RUNTIME_DIRECTORY") or os.geteuid() == 0:
        return own
    if not os.path.lexists(own / SOCKET_FILE) and os.path.isdir(SYSTEM_RUNTIME_DIR):
        return SYSTEM_RUNTIME_DIR
    return own


def state_dir(cfg: RuntimeConfig, environ: Mapping[str, str] = os.environ) -> Path:
    """``runtime.state_dir``, else ``$STATE_DIRECTORY`` (systemd), else /var/lib/gpcd as root,
    else ``$XDG_STATE_HOME/gpcd`` (default ~/.local/state/gpcd)."""
    if cfg.state_dir:
        return Path(cfg.state_dir)
    if environ.get("STATE_DIRECTORY"):
        return Path(environ["STATE_DIRECTORY"].split(":")[0])
    if os.geteuid() == 0:
        return Path("/var/lib/gpcd")
    base = environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "gpcd"


def telemetry_path(configured: str | None, environ: Mapping[str, str] = os.environ
                   ) -> Path | None:
    """``runtime.telemetry.path``, else ``$LOGS_DIRECTORY/telemetry.csv`` under systemd, else
    none (no telemetry file)."""
    if configured:
        return Path(configured)
    if environ.get("LOGS_DIRECTORY"):
        return Path(environ["LOGS_DIRECTORY"].split(":")[0]) / "telemetry.csv"
    return None
