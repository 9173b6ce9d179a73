"""``kind: counter`` wheel encoder: a quadrature count from the Linux counter subsystem.

``path`` is ``/sys/bus/counter/devices/counterX/countY/count``; ``ceiling``, ``floor`` and
``count_mode`` are read from the sibling files unless given (floor 0 when absent). The file is
opened once and read with one ``pread`` per cycle. A wrapping count is unwrapped by the shortest
signed difference (:mod:`drivers.unwrap`); in "range limit" or "non-recycle" mode the count does
not wrap, and a count pinned at a limit is a fault, not a still wheel. A device removed from
under us answers ENODEV (or EIO) to the read: a fault with the reason.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from drivers.base import NOTHING, Clock, DriverContext, DriverError, Sample, WheelEncoder
from drivers.unwrap import Unwrapper
from gpcd.configreader import Section

COUNT_MODES = ("normal", "range limit", "non-recycle", "modulo-n",
               "interrupt on terminal count", "hardware retriggerable one-shot",
               "rate generator", "square wave mode", "software triggered strobe",
               "hardware triggered strobe")
"""The kernel's count_mode strings (drivers/counter/counter-sysfs.c, documented in
Documentation/ABI/testing/sysfs-bus-counter): a value outside them is a typo or a kernel newer
than this list, and either would silently lose the pinned-at-a-limit fault."""

LIMITED_MODES = ("range limit", "non-recycle")
"""count_mode values in which the count stops at floor / ceiling instead of wrapping."""


class CounterEncoder(WheelEncoder):
    """θ2 = sign × 2π × unwrapped count / counts_per_rev [rad]."""

    def __init__(self, path: str, counts_per_rev: float, clock: Clock, *, sign: int = 1,
                 ceiling: int | None = None, floor: int | None = None,
                 count_mode: str | None = None) -> None:
        super().__init__()
        self.path = path
        self.rad_per_count = sign * 2.0 * math.pi / counts_per_rev
        self.clock = clock
        self.ceiling = ceiling
        self.floor = floor
        self.count_mode = count_mode
        self.unwrapper: Unwrapper | None = None
        self.limited = False
        self.fd = -1

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> CounterEncoder:
        path = options.string("path", "/sys/bus/counter/devices/counter0/count0/count")
        counts = options.number("counts_per_rev", 2000.0, above=0.0)
        ceiling = options.optional_integer("ceiling", minval=1)
        floor = options.optional_integer("floor", minval=0)
        if ceiling is not None and floor is not None and ceiling <= floor:
            raise options.error("ceiling", f"must be above floor ({floor}), not {ceiling}")
        mode = (options.choice("count_mode", "normal", COUNT_MODES)
                if options.has("count_mode") else None)
        return cls(path, counts, ctx.clock, sign=options.sign("sign"), ceiling=ceiling,
                   floor=floor, count_mode=mode)

    def _sibling(self, name: str) -> str | None:
        try:
            return (Path(self.path).parent / name).read_text().strip()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise DriverError(f"encoder: cannot read {Path(self.path).parent / name}: "
                              f"{exc.strerror}") from None

    def _sibling_int(self, name: str) -> int | None:
        text = self._sibling(name)
        if text is None:
            return None
        try:
            return int(text)
        except ValueError:
            raise DriverError(f"encoder: {Path(self.path).parent / name} holds {text!r}, "
                              "not a count") from None

    def open(self) -> None:
        ceiling = self.ceiling if self.ceiling is not None else self._sibling_int("ceiling")
        floor = self.floor if self.floor is not None else (self._sibling_int("floor") or 0)
        mode = self.count_mode
        if mode is None:
            mode = self._sibling("count_mode")
            if mode is not None and mode not in COUNT_MODES:
                raise DriverError(f"encoder: {Path(self.path).parent / 'count_mode'} holds "
                                  f"{mode!r}, not one of {', '.join(COUNT_MODES)}: set "
                                  "drivers.encoder.count_mode to the mode the counter is in")
        if ceiling is None:
            raise DriverError(f"encoder: no ceiling beside {self.path}: set drivers.encoder."
                              "ceiling (the largest count, e.g. 65535 for 16 bits)")
        if ceiling <= floor:
            raise DriverError(f"encoder: ceiling {ceiling} is not above floor {floor} "
                              f"for {self.path}")
        self.ceiling, self.floor, self.count_mode = ceiling, floor, mode
        self.limited = mode in LIMITED_MODES
        self.unwrapper = Unwrapper(ceiling - floor + 1)
        try:
            self.fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError as exc:
            raise DriverError(f"encoder: cannot open {self.path}: {exc.strerror}") from None

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def _read(self, sample: Sample) -> int:
        if self.fd < 0:
            return NOTHING
        try:
            text = os.pread(self.fd, 32, 0)
        except OSError as exc:
            self.fault_reason = f"encoder {self.path} lost: {exc.strerror}"
            return NOTHING
        now = self.clock()
        try:
            raw = int(text)
        except ValueError:
            self.bad_bytes += len(text) or 1
            return NOTHING
        if self.limited and (raw >= self.ceiling or raw <= self.floor):  # type: ignore[operator]
            self.fault_reason = (f"encoder count {raw} pinned at a limit of a {self.count_mode!r} "
                                 f"counter [{self.floor}, {self.ceiling}]: preset the count "
                                 "between the limits or use count_mode normal")
            return NOTHING
        unwrapper = self.unwrapper
        assert unwrapper is not None
        # A range-limited count cannot wrap: its difference is the motion itself.
        total = raw if self.limited else unwrapper.update(raw)
        sample.value = total * self.rad_per_count
        return now

    def counters(self) -> dict[str, int]:
        return {"samples": self.samples, "bad_bytes": self.bad_bytes}
