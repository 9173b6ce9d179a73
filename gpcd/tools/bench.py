"""``gpcd bench``: the project's cyclictest — can this computer hold the control rate?

A bare loop (the same :class:`gpcd.runtime.loop.Loop`, an empty cycle) and the full control loop
(the daemon's service of :mod:`gpcd.runtime.service` on sim drivers, with its telemetry file and
control socket) run in alternating blocks, so both see the same machine noise; then the
controller step alone is timed. Real-time settings are applied as the daemon applies them.

Both are timed on the config's own simulation — ``sim.initial_tilt_deg`` and
``sim.disturbances`` — so a constrained law is timed while its constraints are active (a recovery
near the bound, a push), not at the upright rest. The full blocks are one run on a clock that
stops between them (:class:`PausedClock`): the plant sees continuous time, starts at the sim's
start, and restarts there at a safety fault or once ``sim.duration_s`` has run."""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext, Sample
from drivers.registry import build_all
from gpcd.config import Config
from gpcd.controller import make_step
from gpcd.gain import gain_for
from gpcd.gpc import Gain
from gpcd.runtime import logs, rt
from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.loop import Loop, LoopStats, percentiles, sleep_then_spin
from gpcd.runtime.service import DaemonService, build_service
from gpcd.safety import FAULT, IDLE, Supervisor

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
    """``config`` on sim drivers at ``period_s``, its horizon stretched to keep N·T; its ``sim``
    start and disturbances kept."""
    c = config.controller
    horizon = max(c.horizon, math.ceil(c.horizon * c.period_s / period_s - 1e-9))
    return dataclasses.replace(
        config,
        controller=dataclasses.replace(c, period_s=period_s, horizon=horizon),
        drivers=type(config.drivers)(),
        safety=dataclasses.replace(config.safety, arming="auto"),
    )


class PausedClock:
    """The monotonic clock [ns] less the time spent paused, standing still while paused: the
    full blocks' plant time. It starts paused."""

    __slots__ = ("paused_ns", "since_ns")

    def __init__(self) -> None:
        self.paused_ns = 0
        self.since_ns: int | None = time.monotonic_ns()

    def __call__(self) -> int:
        since = self.since_ns
        return (time.monotonic_ns() if since is None else since) - self.paused_ns

    def pause(self) -> None:
        if self.since_ns is None:
            self.since_ns = time.monotonic_ns()

    def resume(self) -> None:
        if self.since_ns is not None:
            self.paused_ns += time.monotonic_ns() - self.since_ns
            self.since_ns = None


class _SimRun:
    """The full blocks' one run of the config's simulation, restarted from its start at a safety
    fault or once ``sim.duration_s`` has run (counted)."""

    def __init__(self, config: Config, workdir: Path, clock: PausedClock,
                 stats: LoopStats) -> None:
        self.config = config
        self.workdir = workdir
        self.clock = clock
        self.stats = stats
        self.duration_ns = round(config.sim.duration_s * 1e9)
        self.gain = gain_for(config)
        self.service: DaemonService | None = None
        self.supervisor = Supervisor(armed=True)
        self.start_ns = 0
        self.restarts = 0
        self.faults: list[str] = []
        self.qp_solves = 0
        """cgpc: the timed cycles whose QP ran (a bound active), over every run."""
        self.qp_fallbacks = 0

    def current(self) -> DaemonService:
        """The service to run the next block on: a new run when the last one is over."""
        service = self.service
        if service is not None:
            fault = self.supervisor.fault_reason if self.supervisor.state == FAULT else None
            if fault is None and self.clock() - self.start_ns < self.duration_ns:
                return service
            self.restarts += 1
            self.close()
        self.supervisor = Supervisor(armed=True)
        self.start_ns = self.clock()
        self.service = _full_service(self.config, self.workdir, self.clock, self.stats,
                                     self.supervisor, self.gain)
        return self.service

    def close(self) -> None:
        """End the run, its fault (if any) counted."""
        if self.service is not None:
            if self.supervisor.state == FAULT and self.supervisor.fault_reason is not None:
                self.faults.append(self.supervisor.fault_reason)
            law = self.service.control.work.step.law
            if law is not None:
                self.qp_solves += law.solves
                self.qp_fallbacks += law.fallbacks
            self.service.close()
            self.service = None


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


def _full_service(config: Config, workdir: Path, clock: Any, stats: LoopStats,
                  supervisor: Supervisor, gain: Gain) -> DaemonService:
    """The daemon's own wiring (telemetry file, control socket) on sim drivers, silent."""
    drivers = build_all(DriverContext.from_config(config, clock))
    return build_service(config, drivers, supervisor, clock, gain=gain,
                         telemetry_path=workdir / "telemetry.csv",
                         socket_path=workdir / "control.sock", state_dir=None,
                         log=logs.silent(), stats=stats)


def latency_summary(lat_us: np.ndarray, late_threshold_us: float) -> dict[str, Any]:
    """A block kind's cycles, wake-latency percentiles [µs] and late share (None: no cycle)."""
    return {"cycles": int(lat_us.size), "wake_latency_us": percentiles(lat_us),
            "late_share": float(np.mean(lat_us > late_threshold_us)) if lat_us.size else None}


@dataclass
class Inputs:
    """What the step was given, cycle by cycle: each sensor's sample (value, stamp [ns]) or
    none new (``has_*`` False), and the cycle's time [ns]. Flat lists of numbers, so a replay
    keeps no heap of objects for the garbage collector to walk."""

    has_body: list[bool] = field(default_factory=list)
    body_value: list[float] = field(default_factory=list)
    body_stamp_ns: list[int] = field(default_factory=list)
    has_wheel: list[bool] = field(default_factory=list)
    wheel_value: list[float] = field(default_factory=list)
    wheel_stamp_ns: list[int] = field(default_factory=list)
    now_ns: list[int] = field(default_factory=list)

    def add(self, body: Sample | None, wheel: Sample | None, now_ns: int) -> None:
        self.has_body.append(body is not None)
        self.body_value.append(0.0 if body is None else body.value)
        self.body_stamp_ns.append(0 if body is None else body.stamp_ns)
        self.has_wheel.append(wheel is not None)
        self.wheel_value.append(0.0 if wheel is None else wheel.value)
        self.wheel_stamp_ns.append(0 if wheel is None else wheel.stamp_ns)
        self.now_ns.append(now_ns)

    def __len__(self) -> int:
        return len(self.now_ns)


def record_inputs(config: Config, cycles: int) -> Inputs:
    """The step's inputs over the first ``cycles`` cycles of the config's simulation (lockstep,
    virtual clock), up to ``sim.duration_s`` or the first safety fault."""
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(config, clock))
    supervisor = Supervisor(armed=True)
    step = make_step(config, gain_for(config), supervisor)
    step.reset(clock())
    period_ns = round(config.controller.period_s * 1e9)
    n = max(1, min(cycles, round(config.sim.duration_s * 1e9 / period_ns)))
    inputs = Inputs()
    for _ in range(n):
        now = clock()
        s1, s2 = drivers.inclinometer.poll(), drivers.encoder.poll()
        inputs.add(s1, s2, now)
        drivers.motor.write(step.step(s1, s2, now))
        if supervisor.state == FAULT:
            break
        clock.advance(period_ns)
    return inputs


def time_step(config: Config, calls: int = 20_000) -> dict[str, float | int | None]:
    """The controller step alone [µs per call]: p50 and p99 over batches of 100 calls, replaying
    the inputs of the config's simulation (:func:`record_inputs`) — the commands, and any
    constraint a law meets, are those of the closed loop — from its start again at its end.
    Each call is timed on its own (perf_counter_ns around it, ~0.1 µs of it the timer's)."""
    inputs = record_inputs(config, calls)
    supervisor = Supervisor(armed=True)
    step = make_step(config, gain_for(config), supervisor)
    body, wheel = Sample(), Sample()
    batch = 100
    per_call = np.empty(max(1, calls // batch))
    clock = time.perf_counter_ns
    n = len(inputs)
    i = n
    for b in range(per_call.size):
        elapsed = 0
        for _ in range(batch):
            if i == n:
                supervisor.state = IDLE  # the replay restarts as recorded, armed
                supervisor.fault_reason = None
                step.reset(inputs.now_ns[0])
                i = 0
            s1 = s2 = None
            if inputs.has_body[i]:
                body.value, body.stamp_ns = inputs.body_value[i], inputs.body_stamp_ns[i]
                s1 = body
            if inputs.has_wheel[i]:
                wheel.value, wheel.stamp_ns = inputs.wheel_value[i], inputs.wheel_stamp_ns[i]
                s2 = wheel
            now = inputs.now_ns[i]
            i += 1
            t0 = clock()
            step.step(s1, s2, now)
            elapsed += clock() - t0
        per_call[b] = elapsed / batch / 1000.0
    return {"p50": round(float(np.median(per_call)), 2),
            "p99": round(float(np.percentile(per_call, 99)), 2),
            "replayed_cycles": n}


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
    report = rt.apply(config.runtime.realtime)
    blocks = max(2, round(duration_s / BLOCK_S))
    full_cycles = round((blocks // 2) * BLOCK_S / period_s) + 16 * blocks
    full_stats = LoopStats(period_ns, capacity=full_cycles)
    sim_clock = PausedClock()
    try:
        with tempfile.TemporaryDirectory(prefix="gpcd-bench-") as tmp:
            sim_run = _SimRun(cfg, Path(tmp), sim_clock, full_stats)
            try:
                for b in range(blocks):
                    if progress is not None:
                        progress(b, blocks)
                    if b % 2 == 0:
                        stats = LoopStats(period_ns, capacity=round(2 * BLOCK_S / period_s) + 16)
                        loop = Loop(period_ns, clock, wait, stats)
                        loop.run(_Bare(clock, clock() + round(BLOCK_S * 1e9)))
                        bare_lat.append(stats.latencies_us())
                        continue
                    service = sim_run.current()  # built while the plant's time stands still
                    sim_clock.resume()
                    loop = Loop(period_ns, sim_clock, sleep_then_spin(sim_clock), full_stats,
                                on_overrun=service.on_overrun)
                    loop.run(_Block(service, sim_clock, sim_clock() + round(BLOCK_S * 1e9)))
                    sim_clock.pause()
            finally:
                sim_run.close()
            if progress is not None:
                progress(blocks, blocks)
    finally:
        rt.release(report)
    late_us = period_s * 1e6 / 10
    bare = np.concatenate(bare_lat)
    full = full_stats.latencies_us()
    return {
        "period_s": period_s,
        "horizon": cfg.controller.horizon,
        "duration_s": duration_s,
        "late_threshold_us": late_us,
        "bare": latency_summary(bare, late_us),
        "daemon": {**latency_summary(full, late_us), "work_us": percentiles(full_stats.work_us()),
                   "overruns": full_stats.overruns},
        "step_us": time_step(cfg),
        "sim": {"initial_tilt_deg": cfg.sim.initial_tilt_deg,
                "disturbances": len(cfg.sim.disturbances), "duration_s": cfg.sim.duration_s,
                "restarts": sim_run.restarts, "faults": sim_run.faults,
                **({"qp_solves": sim_run.qp_solves, "qp_fallbacks": sim_run.qp_fallbacks}
                   if cfg.controller.kind == "cgpc" else {})},
        "realtime": {"applied": list(report.applied), "warnings": list(report.warnings)},
    }

