"""``gpcd probe``'s logic: read the inclinometer and the encoder at the control period, the motor
untouched (a ``kind: none`` motor stands in for it, so the real one is never opened)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from drivers.base import Clock, DriverContext, Inclinometer, WheelEncoder
from drivers.registry import Drivers, build_all
from gpcd.config import Config
from gpcd.runtime.loop import Loop, sleep_then_spin

ROLES = ("inclinometer", "encoder")
"""The drivers a probe reads, in the order it reads them."""


@dataclass
class SensorStats:
    """One sensor's readings over a probe: angles [rad], times [ns]."""

    samples: int = 0
    first: float = math.nan
    last: float = math.nan
    low: float = math.inf
    high: float = -math.inf
    max_gap_ns: int = 0
    last_ns: int | None = None
    counters: dict[str, int] = field(default_factory=dict)
    fault: str | None = None

    def add(self, value: float, stamp_ns: int) -> None:
        if self.samples == 0:
            self.first = value
        elif self.last_ns is not None:
            self.max_gap_ns = max(self.max_gap_ns, stamp_ns - self.last_ns)
        self.samples += 1
        self.last = value
        self.low = min(self.low, value)
        self.high = max(self.high, value)
        self.last_ns = stamp_ns

    def to_json(self, duration_s: float) -> dict[str, Any]:
        def deg(x: float) -> float | None:
            return math.degrees(x) if math.isfinite(x) else None

        return {"samples": self.samples, "rate_hz": self.samples / duration_s,
                "first_deg": deg(self.first), "last_deg": deg(self.last),
                "min_deg": deg(self.low), "max_deg": deg(self.high),
                "travel_deg": deg(self.last - self.first),
                "max_gap_ms": self.max_gap_ns * 1e-6 if self.samples > 1 else None,
                "counters": self.counters, "fault": self.fault}


Report = Callable[[float, dict[str, SensorStats], Drivers], None]
"""Told every ``every_s`` of a probe: the time [s] since its start, the stats, the drivers."""


class _Reading:
    """The probe as a :class:`gpcd.runtime.loop.Service`: each cycle polls both sensors; the
    slack reports when due and ends the loop at ``end_ns`` or once both sensors faulted."""

    def __init__(self, drivers: Drivers, stats: dict[str, SensorStats], clock: Clock,
                 start_ns: int, end_ns: int, report: Report | None, every_ns: int) -> None:
        self.drivers = drivers
        self.sensors: dict[str, Inclinometer | WheelEncoder] = {
            "inclinometer": drivers.inclinometer, "encoder": drivers.encoder}
        self.stats = stats
        self.clock = clock
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.report = report
        self.every_ns = every_ns
        self.next_report_ns = start_ns

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        for role, d in self.sensors.items():
            s = d.poll()
            st = self.stats[role]
            if s is not None:
                st.add(s.value, s.stamp_ns)
            st.fault = st.fault or d.fault_reason

    def slack(self, next_deadline_ns: int) -> bool:
        now = self.clock()
        if self.report is not None and now >= self.next_report_ns:
            self.next_report_ns += self.every_ns
            self.report((now - self.start_ns) * 1e-9, self.stats, self.drivers)
        if all(st.fault for st in self.stats.values()):
            return False
        return next_deadline_ns < self.end_ns


def probe(config: Config, duration_s: float, report: Report | None = None,
          every_s: float = 0.2) -> dict[str, SensorStats]:
    """Poll both sensors every ``config.controller.period_s`` for ``duration_s`` [s] on the
    monotonic clock; ``report`` is told every ``every_s`` [s]. The drivers' counters are taken
    before they close, whatever ends the probe (an exception of ``report`` included)."""
    clock = time.monotonic_ns
    sensors_only = replace(config, drivers=config.drivers.without_motor())  # never the motor
    stats = {role: SensorStats() for role in ROLES}
    period_ns = round(config.controller.period_s * 1e9)
    with build_all(DriverContext.from_config(sensors_only, clock)).opened() as drivers:
        try:
            start = clock()
            reading = _Reading(drivers, stats, clock, start, start + round(duration_s * 1e9),
                               report, round(every_s * 1e9))
            Loop(period_ns, clock, sleep_then_spin(clock)).run(reading)
        finally:
            for role, d in zip(ROLES, drivers.all()):
                stats[role].counters = d.counters()
    return stats
