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
from gpcd.runtime import logs
from gpcd.runtime.loop import Loop, LoopStats, percentiles, sleep_then_spin
from gpcd.runtime.service import DaemonService, build_service
from gpcd.safety import Supervisor
from gpcd.tools.bench import bench_config

BLOCK_S = 0.5
"""One block [s]: the monitor reconnects within 50 ms of a block's start."""
KINDS = ("bare", "daemon", "monitored")


class _Until:
    """A service (None: an empty cycle) that ends at ``end_ns``."""

    def __init__(self, service: DaemonService | None, end_ns: int) -> None:
        self.service = service
        self.end_ns = end_ns
        self.cycle = service.cycle if service is not None else self._nothing

    @staticmethod
    def _nothing(index: int, deadline_ns: int, wake_ns: int) -> None:
        pass

    def slack(self, next_deadline_ns: int) -> bool:
        more = self.service is None or self.service.slack(next_deadline_ns)
        return more and time.monotonic_ns() < self.end_ns


def measure(config: Config, period_s: float, duration_s: float, quiet_dir: Path,
            watched_dir: Path) -> dict[str, Any]:
    """Blocks of :data:`KINDS` in turn for ``duration_s`` in all; per kind its cycles, wake
    latency percentiles [µs], late share (woken > T/10 late) and overruns, and for
    ``monitored`` the feed's rows sent and dropped and the blocks a subscriber was attached."""
    cfg = bench_config(config, period_s)
    period_ns = round(period_s * 1e9)
    clock = time.monotonic_ns
    lat: dict[str, list[np.ndarray]] = {k: [] for k in KINDS}
    overruns = dict.fromkeys(KINDS, 0)
    feed = {"rows_sent": 0, "rows_dropped": 0, "blocks": 0, "attached_blocks": 0}
    blocks = max(3, round(duration_s / BLOCK_S))
    for b in range(blocks):
        kind = KINDS[b % 3]
        stats = LoopStats(period_ns, capacity=round(2 * BLOCK_S / period_s) + 16)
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
        try:
            loop.run(_Until(service, clock() + round(BLOCK_S * 1e9)))
        finally:
            if service is not None:
                service.close()
        lat[kind].append(stats.latencies_us())
        overruns[kind] += stats.overruns
        pub = service.scheduler.publisher if service is not None else None
        if kind == "monitored" and pub is not None:
            feed["blocks"] += 1
            feed["attached_blocks"] += pub.accepted > 0
            feed["rows_sent"] += pub.sent
            feed["rows_dropped"] += pub.dropped
    late_us = period_s * 1e6 / 10
    out: dict[str, Any] = {"period_s": period_s, "horizon": cfg.controller.horizon,
                           "late_threshold_us": late_us}
    for kind in KINDS:
        a = np.concatenate(lat[kind])
        out[kind] = {"cycles": int(a.size), "wake_latency_us": percentiles(a),
                     "late_share": float(np.mean(a > late_us)), "overruns": overruns[kind]}
    out["monitored"]["feed"] = feed
    return out
