"""Clocks the loop can run on: integer nanoseconds, monotonic."""

from __future__ import annotations


class VirtualClock:
    """A clock that moves only when told: lockstep simulation and tests of the loop."""

    __slots__ = ("now_ns",)

    def __init__(self, start_ns: int = 0) -> None:
        self.now_ns = start_ns

    def __call__(self) -> int:
        return self.now_ns

    def advance(self, dt_ns: int) -> None:
        self.now_ns += dt_ns

    def sleep_until(self, deadline_ns: int) -> None:
        """'Sleep': jump to the deadline (never backwards)."""
        if deadline_ns > self.now_ns:
            self.now_ns = deadline_ns
