"""``gpcd probe``: read the inclinometer and the encoder live, the motor untouched (not opened).

The first commissioning step: tilt the body towards its positive side (θ1 must rise) and turn
the wheel by hand in its positive direction (θ2 must rise); watch the sample rate and the bad
bytes. Exit status 1 when a sensor faulted or sent nothing valid.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from drivers.base import Driver, DriverContext
from drivers.registry import build
from gpcd.cli import EXIT_FAILURE, EXIT_OK, add_common, config_of, positive_float, print_json

PRINT_EVERY_S = 0.2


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


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("probe", help="read the sensors live; the motor is not touched")
    add_common(p)
    p.add_argument("--duration", type=positive_float, default=5.0, metavar="S",
                   help="seconds to read (default 5)")
    p.set_defaults(func=main)


def probe(config: Any, duration_s: float, live: bool) -> dict[str, SensorStats]:
    """Poll both sensors at the control period for ``duration_s`` [s]."""
    clock = time.monotonic_ns
    ctx = DriverContext.from_config(config, clock)
    sensors: dict[str, Driver] = {role: build(config.drivers.spec(role), role, ctx)
                                  for role in ("inclinometer", "encoder")}
    stats = {role: SensorStats() for role in sensors}
    opened: list[Driver] = []
    period_ns = round(config.controller.period_s * 1e9)
    try:
        for d in sensors.values():
            d.open()
            opened.append(d)
        start = deadline = clock()
        next_print = start
        end = start + round(duration_s * 1e9)
        while deadline < end:
            for role, d in sensors.items():
                s = d.poll()  # type: ignore[attr-defined]
                if s is not None:
                    stats[role].add(s.value, s.stamp_ns)
                stats[role].fault = stats[role].fault or d.fault_reason
            now = clock()
            if live and now >= next_print:
                next_print += round(PRINT_EVERY_S * 1e9)
                print(_line((now - start) * 1e-9, stats, sensors), flush=True)
            if all(st.fault for st in stats.values()):
                break
            deadline += period_ns
            wait = deadline - clock()
            if wait > 0:
                time.sleep(wait * 1e-9)
    finally:
        for role, d in sensors.items():
            stats[role].counters = d.counters()
        for d in reversed(opened):
            d.close()
    return stats


def _line(t_s: float, stats: dict[str, SensorStats], sensors: dict[str, Driver]) -> str:
    s1, s2 = stats["inclinometer"], stats["encoder"]
    travel = s2.last - s2.first  # an encoder's absolute count means nothing: its motion does
    return (f"t {t_s:6.2f} s  theta1 {math.degrees(s1.last):+8.3f} deg ({s1.samples} samples, "
            f"{sensors['inclinometer'].bad_bytes} bad bytes)  theta2 {math.degrees(travel):+9.2f}"
            f" deg since start = {travel / (2 * math.pi):+7.3f} rev ({s2.samples} samples)")


def main(args: argparse.Namespace) -> int:
    try:
        return _main(args)
    except BrokenPipeError:
        # The reader went away (``gpcd probe | head -1``): the sensors are closed, and what it
        # read was all it wanted. Stdout goes to /dev/null so the exit's flush stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


def _main(args: argparse.Namespace) -> int:
    config = config_of(args)
    stats = probe(config, args.duration, live=not args.json)
    if args.json:
        print_json({"duration_s": args.duration,
                    **{role: st.to_json(args.duration) for role, st in stats.items()}})
    else:
        for role, st in stats.items():
            j = st.to_json(args.duration)
            span = ("no valid sample" if st.samples == 0 else
                    f"{j['min_deg']:+.3f} .. {j['max_deg']:+.3f} deg")
            print(f"{role}: {st.samples} samples ({j['rate_hz']:.1f} Hz), {span}, "
                  f"counters {st.counters}" + (f", FAULT {st.fault}" if st.fault else ""))
    problems = [f"{role}: {st.fault or 'no valid sample'}" for role, st in stats.items()
                if st.fault or st.samples == 0]
    if problems:
        print(f"gpcd probe: {'; '.join(problems)}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK
