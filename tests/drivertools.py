"""Helpers for the driver tests: build a driver from an options mapping as the registry does;
an emulated rig with its real drivers on a virtual clock."""

from __future__ import annotations

import select
import sys
from contextlib import ExitStack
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
    ctx = DriverContext.from_config(config or Config(), clock or VirtualClock(1_000_000_000),
                                    shared)
    return build(DriverSpec(kind, options, key=f"drivers.{role}"), role, ctx)


GPCD = [sys.executable, "-m", "gpcd"]
"""The command line as a subprocess, on this interpreter."""


_OPENED: dict[int, ExitStack] = {}
"""The way out of each rig :func:`emulated_rig` opened, by ``id`` of its drivers."""


def emulated_rig(folder: Path, options: EmulatorOptions, clock: VirtualClock
                 ) -> tuple[Emulator, Config, Drivers]:
    """An opened emulator in ``folder`` and the real drivers of its emitted config, opened
    (:meth:`Drivers.opened`) until :func:`close_rig`."""
    stack = ExitStack()
    emulator = Emulator(Config(), folder, options, clock=clock)
    emulator.open()
    stack.callback(emulator.close)
    config = parse(emulator.rig_config(), "<emitted>")
    drivers = build_all(DriverContext.from_config(config, clock))
    stack.enter_context(drivers.opened())
    _OPENED[id(drivers)] = stack
    return emulator, config, drivers


def wait_for_frames(drivers: Drivers) -> None:
    """On a virtual clock, real time passes only here: let the pty's kernel worker hand over
    what the emulator wrote this period (a serial inclinometer only)."""
    serial = getattr(drivers.inclinometer, "serial", None)
    if serial is not None and not serial.in_waiting:
        select.select([serial.fd], [], [], 0.2)


def close_rig(emulator: Emulator, drivers: Drivers) -> None:
    """Zero and close the drivers of :func:`emulated_rig` in reverse, then its emulator."""
    _OPENED.pop(id(drivers)).close()
