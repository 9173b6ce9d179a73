"""Telemetry: a preallocated per-cycle record ring, and a size-rotated CSV writer.

The control cycle stores numbers into slots of a ring allocated at start (no container is
created per cycle); the writer formats rows in the loop's slack. Columns as in DESIGN.md, SI
units; ``t`` is the cycle's scheduled deadline minus the first one's; the state is written by name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TextIO

from gpcd.safety import STATE_NAMES

BASE_COLUMNS = ("cycle", "t", "theta1", "theta1_dot", "theta2", "theta2_dot", "u", "voltage",
                "wake_latency_us", "work_us", "state", "bad_bytes")
TRUTH_COLUMNS = ("theta1_true", "theta1_dot_true", "theta2_dot_true")
_STATE_COLUMN = BASE_COLUMNS.index("state")
_INT_COLUMNS = frozenset((BASE_COLUMNS.index("cycle"), BASE_COLUMNS.index("bad_bytes")))


class TelemetryRing:
    """``capacity`` rows of ``len(columns)`` numbers in one flat list, written by :meth:`put`."""

    def __init__(self, capacity: int, with_truth: bool) -> None:
        self.columns = BASE_COLUMNS + (TRUTH_COLUMNS if with_truth else ())
        self.width = len(self.columns)
        self.capacity = capacity
        self.slots: list[float] = [0.0] * (capacity * self.width)
        self.written = 0
        """Rows put since start; row ``n`` lives at slot ``(n % capacity) * width``."""

    def put(self, cycle: int, t: float, theta1: float, theta1_dot: float, theta2: float,
            theta2_dot: float, u: float, voltage: float, wake_latency_us: float,
            work_us: float, state: int, bad_bytes: int,
            theta1_true: float = 0.0, theta1_dot_true: float = 0.0,
            theta2_dot_true: float = 0.0) -> None:
        """Store one cycle's record; the oldest row is overwritten when the ring is full."""
        s = self.slots
        i = (self.written % self.capacity) * self.width
        s[i] = cycle
        s[i + 1] = t
        s[i + 2] = theta1
        s[i + 3] = theta1_dot
        s[i + 4] = theta2
        s[i + 5] = theta2_dot
        s[i + 6] = u
        s[i + 7] = voltage
        s[i + 8] = wake_latency_us
        s[i + 9] = work_us
        s[i + 10] = state
        s[i + 11] = bad_bytes
        if self.width > 12:
            s[i + 12] = theta1_true
            s[i + 13] = theta1_dot_true
            s[i + 14] = theta2_dot_true
        self.written += 1

    def row(self, n: int) -> list[float]:
        """Row ``n`` (a copy), which must still be in the ring."""
        i = (n % self.capacity) * self.width
        return self.slots[i:i + self.width]

    def format_row(self, n: int) -> str:
        """Row ``n`` as a CSV line."""
        values = self.row(n)
        return ",".join(
            STATE_NAMES[int(v)] if j == _STATE_COLUMN
            else str(int(v)) if j in _INT_COLUMNS else f"{v:.9g}"
            for j, v in enumerate(values)) + "\n"


class CsvWriter:
    """Writes ring rows to ``path``, rotating to ``path.1`` … ``path.keep`` past ``max_bytes``.

    Rows are never dropped: :meth:`drain` writes every row put since the last call (the ring must
    be large enough for the slack between calls; :attr:`lost` counts rows that were not).
    """

    def __init__(self, path: str | Path, ring: TelemetryRing, *, max_bytes: int = 0,
                 keep: int = 0) -> None:
        self.path = Path(path)
        self.ring = ring
        self.max_bytes = max_bytes
        self.keep = keep
        self.next_row = 0
        self.lost = 0
        self.header = ",".join(ring.columns) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.keep > 0 and self.path.exists() and self.path.stat().st_size > 0:
            self._shift()  # the last run's file (one that faulted, say) is kept, not overwritten
        self._file: TextIO = self._open()

    def _open(self) -> TextIO:
        f = open(self.path, "w", encoding="ascii", buffering=1 << 16)
        f.write(self.header)
        self._size = len(self.header)
        return f

    def _shift(self) -> None:
        """path → path.1 → … → path.keep (the oldest dropped)."""
        for n in range(self.keep - 1, 0, -1):
            older = self.path.with_name(f"{self.path.name}.{n}")
            if older.exists():
                os.replace(older, self.path.with_name(f"{self.path.name}.{n + 1}"))
        os.replace(self.path, self.path.with_name(f"{self.path.name}.1"))

    def _rotate(self) -> None:
        self._file.close()
        if self.keep > 0:
            self._shift()
        self._file = self._open()

    def pending(self) -> int:
        return self.ring.written - self.next_row

    def drain(self, max_rows: int | None = None) -> int:
        """Write up to ``max_rows`` pending rows (all when None); returns how many were written."""
        ring = self.ring
        oldest = ring.written - ring.capacity
        if self.next_row < oldest:
            self.lost += oldest - self.next_row
            self.next_row = oldest
        end = ring.written if max_rows is None else min(ring.written, self.next_row + max_rows)
        n = end - self.next_row
        for row in range(self.next_row, end):
            line = ring.format_row(row)
            if self.max_bytes and self._size + len(line) > self.max_bytes:
                self._rotate()
            self._file.write(line)
            self._size += len(line)
        self.next_row = end
        return n

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        """Write every pending row, then close."""
        if not self._file.closed:
            self.drain()
            self._file.close()
