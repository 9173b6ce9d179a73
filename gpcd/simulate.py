"""``gpcd simulate``: the controller step against the sim drivers in lockstep on a virtual clock.

The same drivers, step and telemetry as the daemon, as fast as the machine goes; it ends at the
first safety fault (a fall is a result, not an error). Paper §4's scenarios are configs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.clock import VirtualClock
from gpcd.config import ROLES, Config
from gpcd.configreader import ConfigError
from gpcd.cycle import Cycle, make_step
from gpcd.design import gain_for
from gpcd.safety import FAULT, Supervisor
from gpcd.telemetry import CsvWriter, TelemetryRing

SETTLED_DEG = 0.5
"""|θ1| bound [deg] of "settled" and "stable" (paper scenario 1)."""


@dataclass(frozen=True)
class SimSummary:
    """DESIGN.md's ``simulate --json`` contract."""

    stable: bool
    final_tilt_deg: float
    settling_time_s: float | None
    peak_torque_nm: float
    peak_wheel_speed_rad_s: float
    steps: int
    fault: str | None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class SimRun:
    """A finished run: its summary and its telemetry as columns (name → array)."""

    summary: SimSummary
    columns: dict[str, np.ndarray]


def run(config: Config, duration_s: float, out: str | Path | None = None) -> SimRun:
    """Simulate ``duration_s`` [s] of ``config``; write ``out`` CSV.

    Every driver of ``config`` must be ``kind: sim``, else :class:`ConfigError` by dotted key.
    """
    for role in ROLES:
        spec = config.drivers.spec(role)
        if spec.kind != "sim":
            # A dry-run motor would leave the plant undriven; a real driver has no plant.
            raise ConfigError(config.source, f"drivers.{role}.kind",
                              f"gpcd simulate needs kind: sim, not {spec.kind!r}")
    gain = gain_for(config)
    clock = VirtualClock()
    drivers = build_all(DriverContext(config, clock))
    supervisor = Supervisor(armed=True)
    step = make_step(config, gain, supervisor)
    period_ns = round(config.controller.period_s * 1e9)
    n = max(1, round(duration_s / config.controller.period_s))
    ring = TelemetryRing(n, with_truth=True)
    writer = None
    if out is not None:
        # Opened before the run, so a bad path is refused at once, not after the simulation.
        try:
            writer = CsvWriter(out, ring)
        except OSError as exc:
            raise ConfigError(str(out), "", f"cannot write: {exc.strerror or exc}") from None
    cycle = Cycle(drivers, step, config.motor.torque_per_volt, ring)
    step.reset(clock())
    start = clock()
    for k in range(n):
        deadline = start + k * period_ns
        clock.sleep_until(deadline)
        cycle.control(deadline)
        cycle.record(k, (deadline - start) * 1e-9, 0.0, 0.0)
        if supervisor.state == FAULT:
            break
    if writer is not None:
        writer.close()
    columns = _columns(ring)
    return SimRun(_summarise(columns, config.controller.period_s, supervisor.fault_reason),
                  columns)


def _columns(ring: TelemetryRing) -> dict[str, np.ndarray]:
    rows = np.asarray(ring.slots[:ring.written * ring.width]).reshape(ring.written, ring.width)
    return {name: rows[:, j] for j, name in enumerate(ring.columns)}


def _summarise(c: dict[str, np.ndarray], period_s: float, fault: str | None) -> SimSummary:
    t = c["t"]
    tilt = np.degrees(np.abs(c["theta1_true"]))
    outside = np.nonzero(tilt > SETTLED_DEG)[0]
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] + 1 < t.size:
        settling = float(t[outside[-1] + 1])
    else:
        settling = None
    last_second = t >= t[-1] - 1.0 + 0.5 * period_s
    stable = fault is None and bool(np.max(tilt[last_second]) <= SETTLED_DEG)
    return SimSummary(
        stable=stable,
        final_tilt_deg=float(np.degrees(c["theta1_true"][-1])),
        settling_time_s=settling,
        peak_torque_nm=float(np.max(np.abs(c["u"]))),
        peak_wheel_speed_rad_s=float(np.max(np.abs(c["theta2_dot_true"]))),
        steps=int(t.size),
        fault=fault,
    )


def describe(summary: SimSummary) -> str:
    """A readable paragraph of the summary."""
    s = summary
    settle = "never" if s.settling_time_s is None else f"{s.settling_time_s:.2f} s"
    lines = [
        f"{'stable' if s.stable else 'NOT stable'} after {s.steps} cycles",
        f"final tilt      {s.final_tilt_deg:+.4f} deg",
        f"settling (0.5°) {settle}",
        f"peak torque     {s.peak_torque_nm:.3f} N m",
        f"peak wheel      {s.peak_wheel_speed_rad_s:.1f} rad/s",
    ]
    if s.fault:
        lines.append(f"fault           {s.fault}")
    return "\n".join(lines)

