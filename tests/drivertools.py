"""Helpers for the driver tests: build a driver from an options mapping as the registry does;
an emulated rig with its real drivers on a virtual clock."""

from __future__ import annotations

import select
import sys
from pathlib import Path
from typing import Any

from drivers.base import Driver, DriverContext
from drivers.registry import Drivers, build, build_all
from gpcd.config import Config, DriverSpec, parse
from gpcd.runtime.clock import VirtualClock
from sim.emulator import Emulator, EmulatorOptions


def make(role: str, kind: str, options: dict[str, Any], *, config: Config | None = None,
         clock: VirtualClock | None = None, shared: dict[str, Any] | None = None) -> Driver:
    """Build (no I/O) the ``kind`` driver of ``role`` from ``options``; ConfigError if refused."""
    ctx = DriverContext(config or Config(), clock or VirtualClock(1_000_000_000),
                        {} if shared is None else shared)
    return build(DriverSpec(kind, options, key=f"drivers.{role}"), role, ctx)


GPCD = [sys.executable, "-m", "gpcd"]
"""The command line as a subprocess, on this interpreter."""


def emulated_rig(folder: Path, options: EmulatorOptions, clock: VirtualClock
                 ) -> tuple[Emulator, Config, Drivers]:
    """An opened emulator in ``folder`` and the real drivers of its emitted config, opened."""
    emulator = Emulator(Config(), folder, options, clock=clock)
    emulator.open()
    config = parse(emulator.rig_config(), "<emitted>")
    drivers = build_all(DriverContext(config, clock))
    for d in drivers.all():
        d.open()
    return emulator, config, drivers


def wait_for_frames(drivers: Drivers) -> None:
    """On a virtual clock, real time passes only here: let the pty's kernel worker hand over
    what the emulator wrote this period (a serial inclinometer only)."""
    serial = getattr(drivers.inclinometer, "serial", None)
    if serial is not None and not serial.in_waiting:
        select.select([serial.fd], [], [], 0.2)


def close_rig(emulator: Emulator, drivers: Drivers) -> None:
    for d in drivers.all():
        d.close()
    emulator.close()
