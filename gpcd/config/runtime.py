"""``runtime``: real-time scheduling, the runtime and state folders, telemetry files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gpcd.configreader import Section

MIN_TELEMETRY_BYTES = 65_536
"""``runtime.telemetry.max_bytes`` at least this (some 400 rows of ~150 bytes per file)."""
MAX_TELEMETRY_KEEP = 100
"""``runtime.telemetry.keep`` at most this many rotated files (each rotation renames them all)."""


@dataclass(frozen=True)
class RealtimeConfig:
    enabled: bool = True
    priority: int = 80
    cpu: int | None = None
    lock_memory: bool = True


@dataclass(frozen=True)
class TelemetryConfig:
    path: str | None = None
    max_bytes: int = 100_000_000
    keep: int = 5


@dataclass(frozen=True)
class RuntimeConfig:
    realtime: RealtimeConfig = RealtimeConfig()
    runtime_dir: str | None = None
    state_dir: str | None = None
    telemetry: TelemetryConfig = TelemetryConfig()


def _telemetry_path(t: Section, base: Path | None) -> str | None:
    """``runtime.telemetry.path``; a relative one is taken from ``base``, the config file's
    folder (None for a config that is no file, such as the packaged default: the working
    directory the daemon starts in)."""
    path = t.optional_string("path")
    if path is None:
        return None
    if not path.strip():
        raise t.error("path", "must name a file, not an empty string")
    if base is None or Path(path).is_absolute():
        return path
    return str(base / path)


def read_runtime(s: Section, base: Path | None) -> RuntimeConfig:
    """The ``runtime`` section; ``base`` as for :func:`_telemetry_path`."""
    r = s.section("realtime")
    realtime = RealtimeConfig(
        enabled=r.boolean("enabled", True),
        priority=r.integer("priority", 80, minval=1, maxval=99),
        cpu=r.optional_integer("cpu", minval=0, maxval=1023),
        lock_memory=r.boolean("lock_memory", True),
    )
    r.finish()
    t = s.section("telemetry")
    telemetry = TelemetryConfig(
        path=_telemetry_path(t, base),
        max_bytes=t.integer("max_bytes", TelemetryConfig.max_bytes, minval=MIN_TELEMETRY_BYTES,
                            maxval=1 << 50),
        keep=t.integer("keep", TelemetryConfig.keep, minval=0, maxval=MAX_TELEMETRY_KEEP),
    )
    t.finish()
    return RuntimeConfig(realtime=realtime, runtime_dir=s.optional_string("runtime_dir"),
                         state_dir=s.optional_string("state_dir"), telemetry=telemetry)
