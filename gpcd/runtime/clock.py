"""Clocks the loop can run on: integer nanoseconds, monotonic."""

from __future__ import annotations

import time
from collections.abc import Callable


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


class HeldClock:
    """``time.monotonic_ns`` that stands still until :meth:`start`, then runs continuously on.

    The daemon builds and opens its drivers, locks memory and binds its socket before the loop
    runs — hundreds of milliseconds. On this clock that start-up takes no time, so a sensor is
    not "silent" at the first cycle and the simulated plant does not fall while nobody controls it.
    """

    __slots__ = ("source", "held", "offset")

    def __init__(self, source: Callable[[], int] = time.monotonic_ns) -> None:
        self.source = source
        self.held = source()
        self.offset: int | None = None

    def __call__(self) -> int:
        return self.held if self.offset is None else self.source() - self.offset

    def start(self) -> None:
        if self.offset is None:
            self.offset = self.source() - self.held
