"""Helpers for the driver tests: build a driver from an options mapping as the registry does."""

from __future__ import annotations

from typing import Any

from drivers.base import Driver, DriverContext
from drivers.registry import build
from gpcd.clock import VirtualClock
from gpcd.config import Config, DriverSpec


def make(role: str, kind: str, options: dict[str, Any], *, config: Config | None = None,
         clock: VirtualClock | None = None, shared: dict[str, Any] | None = None) -> Driver:
    """Build (no I/O) the ``kind`` driver of ``role`` from ``options``; ConfigError if refused."""
    ctx = DriverContext(config or Config(), clock or VirtualClock(1_000_000_000),
                        {} if shared is None else shared)
    return build(DriverSpec(kind, options, key=f"drivers.{role}"), role, ctx)
