"""Telemetry: a preallocated per-cycle record ring, and a size-rotated CSV writer.

The control cycle stores numbers into slots of a ring allocated at start (no container is
created per cycle); the writer formats rows in the loop's slack. Columns as in DESIGN.md, SI
units; ``t`` is the cycle's scheduled deadline minus the first one's; the state is written by name.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import TextIO

from gpcd.runtime import safefile
from gpcd.safety import STATE_NAMES

BASE_COLUMNS = ("cycle", "t", "theta1", "theta1_dot", "theta2", "theta2_dot", "u", "voltage",
                "wake_latency_us", "work_us", "state", "bad_bytes", "excitation", "qp_fallbacks")
TRUTH_COLUMNS = ("theta1_true", "theta1_dot_true", "theta2_dot_true")
_STATE_COLUMN = BASE_COLUMNS.index("state")
INT_COLUMNS = frozenset(("cycle", "bad_bytes", "qp_fallbacks"))
"""The counter columns, written as integers (the CSV here, the live feed's rows in
:mod:`gpcd.tools.monitor.feed`)."""
_INT_COLUMNS = frozenset(BASE_COLUMNS.index(name) for name in INT_COLUMNS)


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
            theta2_dot_true: float = 0.0, excitation: float = 0.0,
            qp_fallbacks: int = 0) -> None:
        """Store one cycle's record; the oldest row is overwritten when the ring is full.
        ``excitation``: the share of ``u`` that is ``controller.excitation``'s [N m];
        ``qp_fallbacks``: cgpc's cycles since start that applied the clamped unconstrained law."""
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
        s[i + 12] = excitation
        s[i + 13] = qp_fallbacks
        if self.width > 14:
            s[i + 14] = theta1_true
            s[i + 15] = theta1_dot_true
            s[i + 16] = theta2_dot_true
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


ROTATE_OPS = 4
"""Renames one bounded :meth:`CsvWriter.drain` may spend on a rotation (~10 µs each)."""


class CsvWriter:
    """Writes ring rows to ``path``, rotating to ``path.1`` … ``path.keep`` past ``max_bytes``.

    Rows are never dropped: :meth:`drain` writes every row put since the last call (the ring must
    be large enough for the slack between calls; :attr:`lost` counts rows that were not).

    A rotation renames only the generations that exist, found by one listing of the folder at
    start, never by probing ``keep`` names. A bounded :meth:`drain` spends at most
    :data:`ROTATE_OPS` renames on it, so a long shift is spread over several slack slices while
    the rows keep going to the current file (which then outgrows ``max_bytes`` by what those
    slices bring); an unbounded drain finishes it. A shift cut short by the exit leaves a gap
    in the numbers, which keeps the order: the next shift stops at the gap. ``guarded``, files
    are never opened through a link, and a link or hard link in the way is replaced, not
    written through.

    After a write error (:meth:`fail`) :attr:`error` holds its errno name, and
    :meth:`lost_rows` counts every row not known to be on disk.
    """

    def __init__(self, path: str | Path, ring: TelemetryRing, *, max_bytes: int = 0,
                 keep: int = 0, guarded: bool = False) -> None:
        self.path = Path(path)
        self.guarded = guarded
        """The folder may be another account's (the daemon's telemetry): open every file
        through :mod:`gpcd.runtime.safefile`. Unguarded, ``path`` is the user's choice, a link to
        ``/dev/stdout`` say, and is opened as given."""
        self.ring = ring
        self.max_bytes = max_bytes
        self.keep = keep
        self.next_row = 0
        self.lost = 0
        self.error: str | None = None
        self.flushed_row = 0
        """Rows before this one were flushed to the file without error."""
        self.header = ",".join(ring.columns) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._generations = self._existing_generations() if keep > 0 else 0
        """``path.1`` … ``path.<this>`` exist (the first gap ends the run: nothing past it
        moves)."""
        self._shift_n: int | None = None
        """The next ``path.n`` to move to ``path.n+1`` while a rotation is under way (0: the
        current file itself), else None."""
        self._size = 0
        self._budget: int | None = None
        """Renames the current :meth:`drain` may still spend on a rotation (None: no bound)."""
        if self.keep > 0 and self._nonempty(self.path):
            self._start_rotation()
            self._advance()  # the last run's file (one that faulted, say) is kept
        self._file: TextIO = self._open()

    def _name(self, n: int) -> Path:
        return self.path.with_name(f"{self.path.name}.{n}")

    @staticmethod
    def _nonempty(p: Path) -> bool:
        try:
            return os.lstat(p).st_size > 0
        except FileNotFoundError:
            return False

    def _existing_generations(self) -> int:
        """How many of ``path.1``, ``path.2``, … exist without a gap: one folder listing."""
        prefix = self.path.name + "."
        found: set[int] = set()
        with os.scandir(self.path.parent) as entries:
            for entry in entries:
                tail = entry.name[len(prefix):]
                if entry.name.startswith(prefix) and tail.isdigit() and tail[0] != "0":
                    n = int(tail)
                    if n <= self.keep:
                        found.add(n)
        g = 0
        while g + 1 in found:
            g += 1
        return g

    def _open(self) -> TextIO:
        if self.guarded:
            f = os.fdopen(safefile.recreate(self.path, 0o644), "w", encoding="ascii",
                          buffering=1 << 16)
        else:
            f = open(self.path, "w", encoding="ascii", buffering=1 << 16)  # noqa: SIM115
        f.write(self.header)
        self._size = len(self.header)
        return f

    def _start_rotation(self) -> None:
        self._shift_n = min(self._generations, self.keep - 1)

    def _spend(self) -> bool:
        """Take one rename from this drain's budget; False when it is spent."""
        if self._budget is None:
            return True
        if self._budget <= 0:
            return False
        self._budget -= 1
        return True

    def _advance(self) -> bool:
        """The renames of the rotation under way that the budget allows; True once done (the
        current file is then ``path.1``)."""
        n = self._shift_n
        assert n is not None
        while n > 0 and self._spend():
            os.replace(self._name(n), self._name(n + 1))
            n -= 1
        self._shift_n = n
        if n > 0 or not self._spend():
            return False
        os.replace(self.path, self._name(1))
        self._generations = min(self._generations + 1, self.keep)
        self._shift_n = None
        return True

    def _rotate(self) -> None:
        """Rotate, or go on rotating, the current file within the budget."""
        if self.keep == 0:  # truncate: a new file in place of the old, never through a link
            self._file.close()
            self._file = self._open()
            return
        if self._shift_n is None:
            self._start_rotation()
        if self._advance():
            old, self._file = self._file, self._open()
            old.close()  # flushes the rows still buffered into the renamed file

    def pending(self) -> int:
        return self.ring.written - self.next_row

    def drain(self, max_rows: int | None = None) -> int:
        """Write up to ``max_rows`` pending rows (all when None); returns how many were written.

        Bounded (``max_rows`` given), a rotation costs at most :data:`ROTATE_OPS` renames."""
        ring = self.ring
        oldest = ring.written - ring.capacity
        if self.next_row < oldest:
            self.lost += oldest - self.next_row
            self.next_row = oldest
        end = ring.written if max_rows is None else min(ring.written, self.next_row + max_rows)
        n = end - self.next_row
        self._budget = None if max_rows is None else ROTATE_OPS
        for row in range(self.next_row, end):
            line = ring.format_row(row)
            if self.max_bytes and (self._shift_n is not None
                                   or self._size + len(line) > self.max_bytes):
                self._rotate()
            self._file.write(line)
            self._size += len(line)
        self.next_row = end
        return n

    def flush(self) -> None:
        self._file.flush()
        self.flushed_row = self.next_row

    def fail(self, exc: OSError) -> None:
        """Stop after a write error: :attr:`error` names it, and the rows written since the
        last good flush count as lost (they were in the buffer the disk refused)."""
        self.error = errno.errorcode.get(exc.errno or 0, "EIO")
        self.next_row = self.flushed_row
        try:
            self._file.close()
        except OSError:
            pass

    def lost_rows(self) -> int:
        """Rows that never reached the file: counted losses, and after :meth:`fail` every row
        put since."""
        return self.lost + (self.pending() if self.error is not None else 0)

    def close(self) -> None:
        """Write every pending row, then close (after :meth:`fail`, nothing more is written)."""
        if self.error is not None:
            return
        if not self._file.closed:
            self.drain()
            self._file.close()
