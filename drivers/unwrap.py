"""Unwrapping a count that wraps: a hardware counter or an absolute encoder with a finite range.

A count in [floor, ceiling] that wraps has period ``ceiling − floor + 1``. Between two readings
the wheel is assumed to have moved less than half a period, so the shortest signed difference is
the motion (at 10 ms and a 16-bit counter of 2000 counts/rev that is 1600 rev/s, far beyond any
wheel).
"""

from __future__ import annotations


def wrap_delta(delta: int, period: int) -> int:
    """The shortest signed difference equivalent to ``delta`` modulo ``period``, in
    [−period/2, period/2)."""
    half = period // 2
    return (delta + half) % period - half


class Unwrapper:
    """Accumulates readings of a wrapping count into an unbounded count.

    The first reading is taken as is; each next one adds the shortest signed difference.
    """

    __slots__ = ("period", "last", "total", "started")

    def __init__(self, period: int) -> None:
        if period < 2:
            raise ValueError(f"period must be at least 2 counts, not {period}")
        self.period = period
        self.last = 0
        self.total = 0
        self.started = False

    def update(self, raw: int) -> int:
        """The unwrapped count after reading ``raw``."""
        if self.started:
            self.total += wrap_delta(raw - self.last, self.period)
        else:
            self.total = raw
            self.started = True
        self.last = raw
        return self.total
