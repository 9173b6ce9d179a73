"""The fixed-period control loop: absolute deadlines, sleep then spin, work in the slack.

Deadlines are absolute (``next += period``); after an overrun the missed deadlines are skipped,
never burst through. The wait sleeps until ``spin_ns`` before the deadline, then spins on the
clock, because a sleep's wake-up is late by tens to hundreds of microseconds. One thread does
everything: a Python thread beside the loop wrecks its timing through the GIL, so control-socket
requests, telemetry writes and log output run in the slack after the motor write (:class:`Service`).
Clock and wait are injected, so the same loop runs on a virtual clock whose wait advances time
(``gpcd simulate``, lockstep, and the tests).
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable
from typing import Protocol

import numpy as np

from drivers.base import Clock

SPIN_NS = 200_000
"""How long before a deadline the wait stops sleeping and spins [ns] (DESIGN.md: ~200 µs)."""


class Service(Protocol):
    """What the loop runs: the cycle at each deadline, the slack work after it."""

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        """The control cycle ``index`` scheduled at ``deadline_ns``, woken at ``wake_ns``."""

    def slack(self, next_deadline_ns: int) -> bool:
        """Bounded work until shortly before ``next_deadline_ns``; False ends the loop."""


class Waiter(Protocol):
    def __call__(self, deadline_ns: int) -> None:
        """Return at (or just after) ``deadline_ns``."""


def sleep_then_spin(clock: Clock = time.monotonic_ns, spin_ns: int = SPIN_NS) -> Waiter:
    """The real wait: ``time.sleep`` to ``spin_ns`` before the deadline, then spin."""
    sleep = time.sleep

    def wait(deadline_ns: int) -> None:
        remaining = deadline_ns - clock()
        if remaining > spin_ns:
            sleep((remaining - spin_ns) * 1e-9)
        while clock() < deadline_ns:
            pass

    return wait


class LoopStats:
    """Counters and a ring of the last ``capacity`` wake latencies and work times [ns]."""

    def __init__(self, period_ns: int, capacity: int = 1 << 16) -> None:
        self.period_ns = period_ns
        self.late_threshold_ns = period_ns // 10
        self.capacity = capacity
        self.wake_ns = array("q", bytes(8 * capacity))
        self.work_ns = array("q", bytes(8 * capacity))
        self.cycles = 0
        self.overruns = 0
        self.overruns_in_row = 0
        self.skipped_deadlines = 0
        self.late = 0

    def record(self, wake_latency_ns: int, work_ns: int) -> None:
        i = self.cycles % self.capacity
        self.wake_ns[i] = wake_latency_ns
        self.work_ns[i] = work_ns
        self.cycles += 1
        if wake_latency_ns > self.late_threshold_ns:
            self.late += 1

    def latencies_us(self, first: int = 0) -> np.ndarray:
        """Wake latencies [µs] of cycles ``first`` … now still in the ring (not for the cycle)."""
        return self._window(self.wake_ns, first)

    def work_us(self, first: int = 0) -> np.ndarray:
        return self._window(self.work_ns, first)

    def _window(self, ring: array, first: int) -> np.ndarray:
        first = max(first, self.cycles - self.capacity)
        idx = np.arange(first, self.cycles) % self.capacity
        return np.frombuffer(ring, dtype=np.int64)[idx] / 1000.0


def percentiles(values_us: np.ndarray) -> dict[str, float | None]:
    """p50, p99 and max [µs] of ``values_us`` (None when empty)."""
    if values_us.size == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(values_us, [50, 99])
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1),
            "max": round(float(values_us.max()), 1)}


class Loop:
    """Runs a :class:`Service` at ``period_ns`` on ``clock`` until the service's slack says stop.

    ``on_overrun(count_in_row, skipped)`` is told of each overrun (the cycle ended past the next
    deadline), with how many deadlines it skipped.
    """

    def __init__(self, period_ns: int, clock: Clock, wait: Waiter,
                 stats: LoopStats | None = None,
                 on_overrun: Callable[[int, int], None] | None = None) -> None:
        if period_ns <= 0:
            raise ValueError("period must be > 0")
        self.period_ns = period_ns
        self.clock = clock
        self.wait = wait
        self.stats = stats if stats is not None else LoopStats(period_ns)
        self.on_overrun = on_overrun

    def run(self, service: Service, first_deadline_ns: int | None = None) -> None:
        """Cycle at ``first_deadline_ns`` (default ``clock() + period``), then every period, until
        ``service.slack`` says stop. A lockstep simulation starts at once, at ``clock()``."""
        clock, wait, period, stats = self.clock, self.wait, self.period_ns, self.stats
        deadline = clock() + period if first_deadline_ns is None else first_deadline_ns
        index = 0
        while True:
            wait(deadline)
            wake = clock()
            service.cycle(index, deadline, wake)
            done = clock()
            stats.record(wake - deadline, done - wake)
            index += 1
            deadline += period
            if done >= deadline:
                skipped = (done - deadline) // period + 1
                deadline += skipped * period
                stats.skipped_deadlines += skipped
                stats.overruns += 1
                stats.overruns_in_row += 1
                if self.on_overrun is not None:
                    self.on_overrun(stats.overruns_in_row, skipped)
            else:
                stats.overruns_in_row = 0
            if not service.slack(deadline):
                return
