"""Where the daemon keeps its pid file and socket (runtime) and its fault latch (state)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from gpcd.config import RuntimeConfig

PID_FILE = "gpcd.pid"
SOCKET_FILE = "control.sock"
FAULT_FILE = "fault.json"
RUNNING_FILE = "running"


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
