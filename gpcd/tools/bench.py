"""``gpcd bench``: the project's cyclictest — can this computer hold the control rate?

A bare loop (the same :class:`gpcd.runtime.loop.Loop`, an empty cycle) and the full control loop
(the daemon's service of :mod:`gpcd.runtime.service` on sim drivers, with its telemetry file and
control socket) run in alternating blocks, so both see the same machine noise; then the
controller step alone is timed. Real-time settings are applied as the daemon applies them."""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext, Sample
from drivers.registry import build_all
from gpcd.config import Config
from gpcd.controller import make_step
from gpcd.gain import gain_for
from gpcd.runtime import logs, rt
from gpcd.runtime.loop import Loop, LoopStats, percentiles, sleep_then_spin
from gpcd.runtime.service import DaemonService, build_service
from gpcd.safety import RUNNING, Supervisor

BLOCK_S = 0.25
"""Length of one bare or full block [s]."""
PERIOD_RANGE_S = (1e-4, 0.05)
"""The periods a bench measures [s]: 10 kHz (a horizon of 4000 at the paper's N·T) to 20 Hz
(five cycles a block)."""
MAX_DURATION_S = 3600.0
"""The longest bench [s]: its latencies are kept, 58 MB an hour at 1 kHz."""
MAX_LATE_SHARE = 0.01
"""The verdict's default bound on the daemon loop's late cycles (woken > T/10 late), a share."""
MAX_OVERRUNS = 0
"""The verdict's default bound on the daemon loop's overruns (a cycle that missed its slot)."""

Progress = Callable[[int, int], None]
"""Called between blocks with (blocks done, blocks planned)."""


def bench_config(config: Config, period_s: float) -> Config:
    """``config`` on sim drivers at ``period_s``, upright, its horizon stretched to keep N·T."""
    c = config.controller
    horizon = max(c.horizon, math.ceil(c.horizon * c.period_s / period_s - 1e-9))
    return dataclasses.replace(
        config,
        controller=dataclasses.replace(c, period_s=period_s, horizon=horizon),
        drivers=type(config.drivers)(),
        sim=dataclasses.replace(config.sim, initial_tilt_deg=0.0),
        safety=dataclasses.replace(config.safety, arming="auto"),
    )


class _Bare:
    """An empty cycle: what the loop alone costs."""

    def __init__(self, clock: Any, end_ns: int) -> None:
        self.clock = clock
        self.end_ns = end_ns

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        pass

    def slack(self, next_deadline_ns: int) -> bool:
        return bool(self.clock() < self.end_ns)


class _Block:
    """A full service that ends at ``end_ns``."""

    def __init__(self, service: DaemonService, clock: Any, end_ns: int) -> None:
        self.cycle = service.cycle
        self.service = service
        self.clock = clock
        self.end_ns = end_ns

    def slack(self, next_deadline_ns: int) -> bool:
        return self.service.slack(next_deadline_ns) and self.clock() < self.end_ns


def _full_service(config: Config, workdir: Path, clock: Any, stats: LoopStats) -> DaemonService:
    """The daemon's own wiring (telemetry file, control socket) on sim drivers, silent."""
    drivers = build_all(DriverContext.from_config(config, clock))
    return build_service(config, drivers, Supervisor(armed=True), clock, gain=gain_for(config),
                         telemetry_path=workdir / "telemetry.csv",
                         socket_path=workdir / "control.sock", state_dir=None,
                         log=logs.silent(), stats=stats)


def _summary(lat_us: np.ndarray, late_threshold_us: float) -> dict[str, Any]:
    return {"cycles": int(lat_us.size), "wake_latency_us": percentiles(lat_us),
            "late_share": float(np.mean(lat_us > late_threshold_us)) if lat_us.size else None}


def time_step(config: Config, calls: int = 20_000) -> dict[str, float | None]:
    """The controller step alone [µs per call]: p50 and p99 over batches of 100 calls."""
    supervisor = Supervisor(armed=True)
    step = make_step(config, gain_for(config), supervisor)
    step.reset(0)
    supervisor.state = RUNNING
    body, wheel = Sample(), Sample()
    period_ns = round(config.controller.period_s * 1e9)
    batch = 100
    per_call = np.empty(calls // batch)
    clock = time.perf_counter_ns
    now = 0
    for b in range(per_call.size):
        t0 = clock()
        for _ in range(batch):
            now += period_ns
            body.stamp_ns = wheel.stamp_ns = now
            body.value = 1e-3 * math.sin(now * 1e-9)
            wheel.value += 1e-3
            step.step(body, wheel, now)
        per_call[b] = (clock() - t0) / batch / 1000.0
    return {"p50": round(float(np.median(per_call)), 2),
            "p99": round(float(np.percentile(per_call, 99)), 2)}


def verdict(report: dict[str, Any], max_late_share: float = MAX_LATE_SHARE,
            max_overruns: int = MAX_OVERRUNS) -> dict[str, Any]:
    """Whether the daemon loop of ``report`` (:func:`run`) holds the rate: its late share at
    most ``max_late_share`` and its overruns at most ``max_overruns``; the reasons when not."""
    daemon = report["daemon"]
    late = daemon["late_share"] or 0.0
    reasons = []
    if late > max_late_share:
        reasons.append(f"{100 * late:.2f} % of cycles late (> {report['late_threshold_us']:g} us)"
                       f", above {100 * max_late_share:g} %")
    if daemon["overruns"] > max_overruns:
        reasons.append(f"{daemon['overruns']} overruns, above {max_overruns}")
    return {"holds_rate": not reasons, "max_late_share": max_late_share,
            "max_overruns": max_overruns, "reasons": reasons}


def run(config: Config, period_s: float, duration_s: float,
        progress: Progress | None = None) -> dict[str, Any]:
    """Alternate bare and full blocks for ``duration_s`` in all; returns the JSON report.
    ``progress`` is called between blocks, outside the timed loops."""
    cfg = bench_config(config, period_s)
    period_ns = round(period_s * 1e9)
    clock = time.monotonic_ns
    wait = sleep_then_spin(clock)
    bare_lat: list[np.ndarray] = []
    full_lat: list[np.ndarray] = []
    full_work: list[np.ndarray] = []
    overruns = 0
    report = rt.apply(config.runtime.realtime)
    try:
        with tempfile.TemporaryDirectory(prefix="gpcd-bench-") as tmp:
            blocks = max(2, round(duration_s / BLOCK_S))
            for b in range(blocks):
                stats = LoopStats(period_ns, capacity=round(2 * BLOCK_S / period_s) + 16)
                loop = Loop(period_ns, clock, wait, stats)
                if progress is not None:
                    progress(b, blocks)
                if b % 2 == 0:
                    loop.run(_Bare(clock, clock() + round(BLOCK_S * 1e9)))
                    bare_lat.append(stats.latencies_us())
                    continue
                service = _full_service(cfg, Path(tmp), clock, stats)
                loop.on_overrun = service.on_overrun
                try:
                    loop.run(_Block(service, clock, clock() + round(BLOCK_S * 1e9)))
                finally:
                    service.close()
                full_lat.append(stats.latencies_us())
                full_work.append(stats.work_us())
                overruns += stats.overruns
            if progress is not None:
                progress(blocks, blocks)
    finally:
        rt.release(report)
    late_us = period_s * 1e6 / 10
    bare = np.concatenate(bare_lat)
    full = np.concatenate(full_lat)
    return {
        "period_s": period_s,
        "horizon": cfg.controller.horizon,
        "duration_s": duration_s,
        "late_threshold_us": late_us,
        "bare": _summary(bare, late_us),
        "daemon": {**_summary(full, late_us), "work_us": percentiles(np.concatenate(full_work)),
                   "overruns": overruns},
        "step_us": time_step(cfg),
        "realtime": {"applied": list(report.applied), "warnings": list(report.warnings)},
    }

