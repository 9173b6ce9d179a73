"""The daemon's wake latency with the live view attached, against the same loop without it and a
bare loop, in interleaved blocks of one run (the method of :mod:`gpcd.tools.bench`).

Three kinds of block take turns: ``bare`` (the loop, an empty cycle), ``daemon`` (the daemon's
service on sim drivers, its telemetry file, control socket and live feed in ``quiet_dir``,
which nobody reads) and ``monitored`` (the same service in ``watched_dir``, where the caller runs
``gpcd monitor --runtime-dir watched_dir`` with a client on its stream, in other processes).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.config import Config
from gpcd.gain import gain_for
from gpcd.runtime import logs, rt
from gpcd.runtime.loop import Loop, LoopStats, sleep_then_spin
from gpcd.runtime.service import DaemonService, build_service
from gpcd.safety import Supervisor
from gpcd.tools.bench import bench_config, latency_summary

BLOCK_S = 0.25
"""One block [s]. The monitor connects within about 70 ms of a monitored block's start (its
reconnect pause, the feed's accept interval); only the cycles after that count."""
KINDS = ("bare", "daemon", "monitored")


class _Until:
    """A service (None: an empty cycle) that ends at ``end_ns``; :attr:`attached_at` is the
    first cycle (of ``stats``) after its feed had a subscriber, if it has one."""

    def __init__(self, service: DaemonService | None, end_ns: int, stats: LoopStats) -> None:
        self.service = service
        self.end_ns = end_ns
        self.stats = stats
        self.publisher = service.scheduler.publisher if service is not None else None
        self.attached_at: int | None = None
        self.cycle = service.cycle if service is not None else self._nothing

    @staticmethod
    def _nothing(index: int, deadline_ns: int, wake_ns: int) -> None:
        pass

    def slack(self, next_deadline_ns: int) -> bool:
        more = self.service is None or self.service.slack(next_deadline_ns)
        if self.attached_at is None and self.publisher is not None and self.publisher.subscribers:
            self.attached_at = self.stats.cycles
        return more and time.monotonic_ns() < self.end_ns


def measure(config: Config, period_s: float, duration_s: float, quiet_dir: Path,
            watched_dir: Path) -> dict[str, Any]:
    """Blocks of :data:`KINDS` in turn for ``duration_s`` in all, under the config's real-time
    settings as the daemon (and ``gpcd bench``) applies them; per kind its cycles, wake
    latency percentiles [µs], late share (woken > T/10 late) and overruns, and for
    ``monitored`` the feed's rows sent and dropped and the blocks a subscriber was attached
    in (its cycles before the subscriber came do not count)."""
    cfg = bench_config(config, period_s)
    period_ns = round(period_s * 1e9)
    lat: dict[str, list[np.ndarray]] = {k: [] for k in KINDS}
    overruns = dict.fromkeys(KINDS, 0)
    feed = {"rows_sent": 0, "rows_dropped": 0, "blocks": 0, "attached_blocks": 0}
    blocks = max(3, round(duration_s / BLOCK_S))
    report = rt.apply(config.runtime.realtime)
    try:
        for b in range(blocks):
            _block(cfg, KINDS[b % 3], period_ns, quiet_dir, watched_dir, lat, overruns, feed)
    finally:
        rt.release(report)
    late_us = period_s * 1e6 / 10
    out: dict[str, Any] = {"period_s": period_s, "horizon": cfg.controller.horizon,
                           "late_threshold_us": late_us}
    for kind in KINDS:
        out[kind] = {**latency_summary(np.concatenate(lat[kind]), late_us),
                     "overruns": overruns[kind]}
    out["monitored"]["feed"] = feed
    return out


def _block(cfg: Config, kind: str, period_ns: int, quiet_dir: Path, watched_dir: Path,
           lat: dict[str, list[np.ndarray]], overruns: dict[str, int],
           feed: dict[str, int]) -> None:
    """One block of ``kind``, its figures added to ``lat``, ``overruns`` and ``feed``."""
    clock = time.monotonic_ns
    stats = LoopStats(period_ns, capacity=round(2e9 * BLOCK_S / period_ns) + 16)
    service = None
    if kind != "bare":
        folder = watched_dir if kind == "monitored" else quiet_dir
        drivers = build_all(DriverContext.from_config(cfg, clock))
        service = build_service(cfg, drivers, Supervisor(armed=True), clock,
                                gain=gain_for(cfg), telemetry_path=folder / "telemetry.csv",
                                socket_path=folder / "control.sock", state_dir=None,
                                log=logs.silent(), stats=stats)
    loop = Loop(period_ns, clock, sleep_then_spin(clock), stats,
                service.on_overrun if service is not None else None)
    block = _Until(service, clock() + round(BLOCK_S * 1e9), stats)
    try:
        loop.run(block)
    finally:
        if service is not None:
            service.close()
    if kind == "monitored":
        lat[kind].append(stats.latencies_us(stats.cycles if block.attached_at is None
                                            else block.attached_at))
    else:
        lat[kind].append(stats.latencies_us())
    overruns[kind] += stats.overruns
    pub = service.scheduler.publisher if service is not None else None
    if kind == "monitored" and pub is not None:
        feed["blocks"] += 1
        feed["attached_blocks"] += pub.accepted > 0
        feed["rows_sent"] += pub.sent
        feed["rows_dropped"] += pub.dropped
