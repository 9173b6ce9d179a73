"""``gpcd simulate``: the controller step against the sim drivers in lockstep on a virtual clock.

The same wiring (:func:`gpcd.runtime.cycle.wire`), loop and telemetry as the daemon, on a
virtual clock whose wait advances time, as fast as the machine goes; it ends at the first safety
fault (a fall is a result, not an error). Paper §4's scenarios are configs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.config import ROLES, Config
from gpcd.configreader import ConfigError
from gpcd.gain import gain_for
from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.cycle import Cycle, wire
from gpcd.runtime.loop import Loop, LoopStats
from gpcd.runtime.telemetry import CsvWriter, TelemetryRing
from gpcd.safety import FAULT, Supervisor

SETTLED_DEG = 0.5
"""|θ1| bound [deg] of "settled" and "stable" (paper scenario 1)."""

SETTLED_TORQUE_SHARE = 0.1
"""The torque has settled when its peak-to-peak over the last second is at most this share of
the torque limit (plus :data:`REST_CHATTER_NM` with realistic sensors). A limit cycle swings the
command from rail to rail, 2.0 of the limit (LQR at ΔI = −0.36 from 18°); a genuine recovery
with ideal sensors leaves ≤ 0.031 (LQR at ΔI = −0.30, still converging), 0 for GPC."""

REST_CHATTER_NM = 0.35
"""Peak-to-peak [N m] over one second that realistic sensors add to the command at genuine rest:
twice the worst measured (0.17 N m, any one-second window at rest, 12 seeds of each packaged
realistic config and of sim.yaml/paper-4.2 with the default sensor model). A noisier
``sim.sensor_model`` needs it measured again."""


@dataclass(frozen=True)
class SimSummary:
    """DESIGN.md's ``simulate --json`` contract."""

    stable: bool
    final_tilt_deg: float
    torque_ripple_nm: float
    """Peak-to-peak of the command u [N m] over the last second (see :func:`settled_torque_nm`)."""
    settling_time_s: float | None
    peak_torque_nm: float
    peak_wheel_speed_rad_s: float
    steps: int
    fault: str | None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class SimRun:
    """A finished run: its summary and, when kept, its telemetry as columns (name → array)."""

    summary: SimSummary
    columns: dict[str, np.ndarray]


CHUNK = 1024
"""Rows of the telemetry ring: the summary takes them in, and ``--out`` writes them, each time
the ring fills, so a run of any length holds this many rows, not one per cycle."""

Progress = Callable[[int, int], None]
"""Called between chunks with (cycles done, cycles planned)."""


def run(config: Config, duration_s: float, out: str | Path | None = None, *,
        keep_columns: bool = True, progress: Progress | None = None) -> SimRun:
    """Simulate ``duration_s`` [s] of ``config``; write ``out`` CSV as the rows are produced.

    The summary is computed as the run goes, in bounded memory; ``keep_columns`` (the library's
    default) also keeps every row for :attr:`SimRun.columns`, which ``gpcd simulate`` does not,
    so its memory does not grow with the duration. Every driver of ``config`` must be
    ``kind: sim``, else :class:`ConfigError` by dotted key.
    """
    for role in ROLES:
        spec = config.drivers.spec(role)
        if spec.kind != "sim":
            # A dry-run motor would leave the plant undriven; a real driver has no plant.
            raise ConfigError(config.source, f"drivers.{role}.kind",
                              f"gpcd simulate needs kind: sim, not {spec.kind!r}")
    if out is not None:
        folder = Path(out).parent
        if not folder.is_dir():
            # As gpcd plot: a typo in a folder name is refused, not created.
            raise ConfigError(str(out), "", f"cannot write: no such folder {str(folder)!r}")
    gain = gain_for(config)
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(config, clock))
    supervisor = Supervisor(armed=True)
    period_s = config.controller.period_s
    period_ns = round(period_s * 1e9)
    n = max(1, round(duration_s / period_s))
    work = wire(config, drivers, gain, supervisor, ring_rows=min(n, CHUNK), now_ns=clock())
    writer = None
    if out is not None:
        # Opened before the run, so a bad path is refused at once, not after the simulation.
        try:
            writer = CsvWriter(out, work.ring)
        except OSError as exc:
            raise ConfigError(str(out), "", f"cannot write: {exc.strerror or exc}") from None
    summary = _Summary(work.ring, period_s, keep_columns, settled_torque_nm(config))
    try:
        Loop(period_ns, clock, clock.sleep_until, LoopStats(period_ns, capacity=1)).run(
            _Lockstep(work, n, summary, writer, progress, clock()), first_deadline_ns=clock())
    finally:
        if writer is not None:
            writer.close()  # the rows of an interrupted run are kept
    return SimRun(summary.result(supervisor.fault_reason), summary.columns())


class _Lockstep:
    """The run as the loop's service on the virtual clock: a cycle at each deadline; in the
    slack, each time the ring is full (or the run ends), the summary and ``--out`` take it in.
    Ends after ``cycles`` cycles or at the first safety fault."""

    def __init__(self, work: Cycle, cycles: int, summary: _Summary, writer: CsvWriter | None,
                 progress: Progress | None, start_ns: int) -> None:
        self.work = work
        self.supervisor = work.supervisor
        self.ring = work.ring
        self.cycles = cycles
        self.summary = summary
        self.writer = writer
        self.progress = progress
        self.start_ns = start_ns

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        work = self.work
        work.control(wake_ns)
        work.record(index, (deadline_ns - self.start_ns) * 1e-9, 0.0, 0.0)

    def slack(self, next_deadline_ns: int) -> bool:
        done = self.ring.written
        fault = self.supervisor.state == FAULT
        if not fault and done < self.cycles and done % self.ring.capacity:
            return True
        self.summary.take()
        if self.writer is not None:
            self.writer.drain()
        if fault:
            return False
        if self.progress is not None:
            self.progress(done, self.cycles)
        return done < self.cycles


class _Summary:
    """The figures of :class:`SimSummary`, taken in from the ring a chunk at a time: running
    maxima, the last row outside the settled band, and the last second's tilts."""

    def __init__(self, ring: TelemetryRing, period_s: float, keep_columns: bool,
                 settled_torque_nm: float) -> None:
        self.ring = ring
        self.settled_torque_nm = settled_torque_nm
        self.period_s = period_s
        self.index = {name: j for j, name in enumerate(ring.columns)}
        self.taken = 0
        self.peak_torque = 0.0
        self.peak_wheel = 0.0
        self.last_outside: int | None = None
        """The last row with |θ1| > SETTLED_DEG."""
        self.settle_after: float | None = None
        """t [s] of the row after :attr:`last_outside`."""
        # The last second's rows: at most one second of cycles, plus the one on its edge.
        self.tail_rows = int(1.0 / period_s) + 2
        self.tail_t = np.empty(0)
        self.tail_tilt = np.empty(0)
        self.tail_u = np.empty(0)
        self.final_theta1 = 0.0
        self.kept: list[np.ndarray] | None = [] if keep_columns else None

    def take(self) -> None:
        """Take in the rows put since the last call (all still in the ring)."""
        ring = self.ring
        count = ring.written - self.taken
        if count <= 0:
            return
        first = self.taken % ring.capacity
        rows = np.asarray(ring.slots[first * ring.width:(first + count) * ring.width]
                          ).reshape(count, ring.width)
        if self.kept is not None:
            self.kept.append(rows)
        ix = self.index
        t, theta1 = rows[:, ix["t"]], rows[:, ix["theta1_true"]]
        tilt = np.degrees(np.abs(theta1))
        outside = np.nonzero(tilt > SETTLED_DEG)[0]
        if self.last_outside is not None and self.last_outside == self.taken - 1:
            self.settle_after = float(t[0])  # the previous chunk ended outside
        if outside.size:
            self.last_outside = self.taken + int(outside[-1])
            self.settle_after = float(t[outside[-1] + 1]) if outside[-1] + 1 < count else None
        self.peak_torque = max(self.peak_torque, float(np.max(np.abs(rows[:, ix["u"]]))))
        self.peak_wheel = max(self.peak_wheel,
                              float(np.max(np.abs(rows[:, ix["theta2_dot_true"]]))))
        self.tail_t = np.concatenate((self.tail_t, t))[-self.tail_rows:]
        self.tail_tilt = np.concatenate((self.tail_tilt, tilt))[-self.tail_rows:]
        self.tail_u = np.concatenate((self.tail_u, rows[:, ix["u"]]))[-self.tail_rows:]
        self.final_theta1 = float(theta1[-1])
        self.taken = ring.written

    def result(self, fault: str | None) -> SimSummary:
        self.take()
        if self.last_outside is None:
            settling: float | None = 0.0
        else:
            settling = self.settle_after if self.last_outside + 1 < self.taken else None
        t = self.tail_t
        last_second = t >= t[-1] - 1.0 + 0.5 * self.period_s
        ripple = float(np.ptp(self.tail_u[last_second]))
        stable = (fault is None and bool(np.max(self.tail_tilt[last_second]) <= SETTLED_DEG)
                  and ripple <= self.settled_torque_nm)
        return SimSummary(
            stable=stable,
            final_tilt_deg=float(np.degrees(self.final_theta1)),
            torque_ripple_nm=ripple,
            settling_time_s=settling,
            peak_torque_nm=self.peak_torque,
            peak_wheel_speed_rad_s=self.peak_wheel,
            steps=self.taken,
            fault=fault,
        )

    def columns(self) -> dict[str, np.ndarray]:
        """Every row as columns when kept, else none."""
        if not self.kept:
            return {}
        rows = np.concatenate(self.kept)
        return {name: rows[:, j] for name, j in self.index.items()}


def settled_torque_nm(config: Config) -> float:
    """The largest peak-to-peak [N m] of u over the last second that a stable run may show:
    :data:`SETTLED_TORQUE_SHARE` of the torque limit, plus :data:`REST_CHATTER_NM` with
    realistic sensors (their quantised, noisy samples make u chatter at rest) — never more than
    the limit itself, half a swing from rail to rail, so a small motor's limit cycle is refused
    too (at 0.15 N m the allowance alone would exceed the full swing, 0.30)."""
    limit = config.motor.torque_limit_nm
    if config.sim.sensors == "realistic":
        limit = min(limit, config.sim.sensor_model.drive.torque_limit_nm)
        return min(SETTLED_TORQUE_SHARE * limit + REST_CHATTER_NM, limit)
    return SETTLED_TORQUE_SHARE * limit


def describe(summary: SimSummary) -> str:
    """A readable paragraph of the summary."""
    s = summary
    settle = "never" if s.settling_time_s is None else f"{s.settling_time_s:.2f} s"
    lines = [
        f"{'stable' if s.stable else 'NOT stable'} after {s.steps} cycles",
        f"final tilt      {s.final_tilt_deg:+.4f} deg",
        f"settling (0.5°) {settle}",
        f"torque ripple   {s.torque_ripple_nm:.3f} N m peak-to-peak over the last second",
        f"peak torque     {s.peak_torque_nm:.3f} N m",
        f"peak wheel      {s.peak_wheel_speed_rad_s:.1f} rad/s",
    ]
    if s.fault:
        lines.append(f"fault           {s.fault}")
    return "\n".join(lines)

