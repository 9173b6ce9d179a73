"""The loop's logic on a virtual clock: deadlines, skipped overruns, injected jitter."""

from __future__ import annotations

from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.loop import Loop, LoopStats, percentiles

PERIOD = 1_000_000


class Recorder:
    """A service whose cycles take ``work[i]`` ns and which stops after ``n`` cycles."""

    def __init__(self, clock: VirtualClock, n: int, work: dict[int, int] | None = None) -> None:
        self.clock = clock
        self.n = n
        self.work = work or {}
        self.deadlines: list[int] = []
        self.wakes: list[int] = []
        self.slack_deadlines: list[int] = []

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        self.deadlines.append(deadline_ns)
        self.wakes.append(wake_ns)
        self.clock.advance(self.work.get(index, 10_000))

    def slack(self, next_deadline_ns: int) -> bool:
        self.slack_deadlines.append(next_deadline_ns)
        return len(self.deadlines) < self.n


def test_absolute_deadlines_do_not_drift() -> None:
    clock = VirtualClock(5_000)
    svc = Recorder(clock, 100)
    Loop(PERIOD, clock, clock.sleep_until).run(svc)
    assert svc.deadlines == [5_000 + PERIOD * (k + 1) for k in range(100)]


def test_overrun_skips_missed_deadlines_without_a_burst() -> None:
    clock = VirtualClock(0)
    # cycle 3 takes 3.5 periods: deadlines 5, 6 and 7 are missed; the next cycle runs at 8
    svc = Recorder(clock, 8, work={3: 3 * PERIOD + PERIOD // 2})
    stats = LoopStats(PERIOD)
    overruns: list[tuple[int, int]] = []
    Loop(PERIOD, clock, clock.sleep_until, stats, lambda n, s: overruns.append((n, s))).run(svc)
    got = [d // PERIOD for d in svc.deadlines]
    assert got == [1, 2, 3, 4, 8, 9, 10, 11]
    assert stats.overruns == 1 and stats.skipped_deadlines == 3 and overruns == [(1, 3)]
    assert stats.overruns_in_row == 0  # reset by the next on-time cycle


def test_overruns_in_a_row_are_counted() -> None:
    clock = VirtualClock(0)
    svc = Recorder(clock, 6, work={1: PERIOD + 1, 2: PERIOD + 1, 3: PERIOD + 1})
    seen: list[int] = []
    Loop(PERIOD, clock, clock.sleep_until, on_overrun=lambda n, s: seen.append(n)).run(svc)
    assert seen == [1, 2, 3]


def test_injected_wake_jitter_is_measured() -> None:
    clock = VirtualClock(0)
    jitter = [0, 50_000, 0, 300_000, 20_000] * 20

    def late_wait(deadline: int) -> None:
        clock.sleep_until(deadline)
        clock.advance(jitter[len(svc.wakes)])

    svc = Recorder(clock, len(jitter))
    stats = LoopStats(PERIOD)
    Loop(PERIOD, clock, late_wait, stats).run(svc)
    lat = stats.latencies_us()
    assert list(lat) == [j / 1000 for j in jitter]
    assert stats.late == 20  # 300 µs > 10 % of the period; 50 µs is not
    p = percentiles(lat)
    assert p["max"] == 300.0 and p["p50"] == 20.0
    # jitter does not move the schedule
    assert svc.deadlines == [PERIOD * (k + 1) for k in range(len(jitter))]


def test_stats_window_wraps() -> None:
    stats = LoopStats(PERIOD, capacity=8)
    for k in range(20):
        stats.record(k * 1000, 0)
    assert list(stats.latencies_us()) == [float(k) for k in range(12, 20)]
    assert list(stats.latencies_us(first=17)) == [17.0, 18.0, 19.0]
    assert percentiles(stats.latencies_us(first=100)) == {"p50": None, "p99": None, "max": None}


def test_a_first_deadline_starts_the_schedule_there() -> None:
    """Lockstep (``gpcd simulate``) cycles at once, at ``clock()``, then every period."""
    clock = VirtualClock(7_000)
    svc = Recorder(clock, 3)
    Loop(PERIOD, clock, clock.sleep_until).run(svc, first_deadline_ns=clock())
    assert svc.deadlines == [7_000, 7_000 + PERIOD, 7_000 + 2 * PERIOD]
    assert svc.wakes == svc.deadlines
