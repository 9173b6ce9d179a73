"""The live telemetry feed: the ring's rows to local subscribers (``gpcd monitor``), from the slack.

A ``SOCK_SEQPACKET`` Unix socket, ``monitor.sock`` beside the control socket in the runtime
directory, mode 0660, peers checked by their kernel credentials as the control socket's are
(:func:`gpcd.runtime.control_socket.peer_allowed`). No other address is ever listened on.

Lossy by design, the CSV being the lossless record: each subscriber has its own cursor into the
:class:`~gpcd.runtime.telemetry.TelemetryRing` (by its ``written`` counter, independent of the CSV
writer's), and every send is non-blocking: a subscriber whose socket buffer is full loses that
batch, a subscriber more than :data:`MAX_BATCH_ROWS` behind skips to the newest rows, and both
count as dropped. Bounded: at most :data:`MAX_SUBSCRIBERS`, one accept attempt per
:data:`ACCEPT_INTERVAL_NS`, at most one message per subscriber per slice, each send checked
against the slice's budget.

Messages: the first one after the accept is a JSON object (:meth:`Publisher.header`): the column
names, the period, the clock of ``t``. Every other is a batch of consecutive rows:
:data:`BATCH_HEADER` (the first row's number and the row count), then ``count × width``
native doubles in the ring's column order (the state as its code).
"""

from __future__ import annotations

import json
import os
import socket
import struct
import time
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gpcd.runtime.control_socket import close_local, listen_local, peer_allowed
from gpcd.runtime.telemetry import TelemetryRing

SOCKET_FILE = "monitor.sock"
"""The feed's socket, in the daemon's runtime directory beside ``control.sock``."""
MAX_SUBSCRIBERS = 4
"""Subscribers served at once; a further one is accepted and closed at once."""
MAX_BATCH_ROWS = 128
"""Most rows in one message: 16 columns of 8 bytes, 16 KiB."""
HOLD_NS = 5_000_000
"""Rows wait for a fuller batch at most this long [ns], counted in periods: at 1 kHz five rows
go in a message, at 200 Hz and slower each row goes at once."""
ACCEPT_INTERVAL_NS = 20_000_000
"""How often the slack tries an accept [ns]: one system call, EAGAIN when nobody connects."""
BATCH_HEADER = struct.Struct("=QI")
"""A batch's first row number (the ring's row counter) and its row count."""
SEND_FLAGS = socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL


class Subscriber:
    """One connected reader and its cursor into the ring."""

    __slots__ = ("conn", "next_row", "sent", "dropped")

    def __init__(self, conn: socket.socket, next_row: int) -> None:
        self.conn = conn
        self.next_row = next_row
        """The next ring row to send to it."""
        self.sent = 0
        self.dropped = 0


class Publisher:
    """Listens on ``path`` and sends ``ring``'s rows; :meth:`publish` is one bounded slice.

    ``period_s`` is the control period [s]; ``header`` the extra content of the first message
    (torque limit, arming, …);
    ``t0_ns`` returns the first cycle's deadline on ``CLOCK_MONOTONIC`` [ns] (``t`` of a row is
    its deadline minus that one), or None before the first cycle.
    """

    def __init__(self, path: Path, ring: TelemetryRing, clock: Callable[[], int],
                 period_s: float, header: dict[str, Any],
                 t0_ns: Callable[[], int | None]) -> None:
        self.path = path
        self.period_s = period_s
        self.hold_rows = max(1, min(MAX_BATCH_ROWS // 2, HOLD_NS // max(1, round(period_s * 1e9))))
        """A subscriber's rows go once this many are pending (:data:`HOLD_NS`)."""
        self.ring = ring
        self.clock = clock
        self.info = header
        self.t0_ns = t0_ns
        self.subscribers: list[Subscriber] = []
        self.accepted = 0
        self.refused = 0
        """Peers refused: their credentials, or every slot taken."""
        self.dropped = 0
        """Rows a subscriber did not get: its buffer full, or too far behind."""
        self.sent = 0
        self.last_accept_ns = 0
        self.sock = listen_local(path, socket.SOCK_SEQPACKET, MAX_SUBSCRIBERS)

    def header(self) -> bytes:
        """The first message to a subscriber: JSON of the columns, ``t0_monotonic_ns`` (``t``'s
        origin on ``CLOCK_MONOTONIC``, null before the first cycle) and :attr:`info`."""
        t0 = self.t0_ns()
        if t0 is not None:  # the daemon's clock may be offset (HeldClock): to CLOCK_MONOTONIC
            t0 += time.monotonic_ns() - self.clock()
        return json.dumps({"columns": list(self.ring.columns), "pid": os.getpid(),
                           "period_s": self.period_s, "t0_monotonic_ns": t0,
                           **self.info}).encode()

    def publish(self, now_ns: int, budget_end_ns: int) -> None:
        """One slice: maybe an accept, then at most one batch to each subscriber with
        :attr:`hold_rows` pending, while the clock is before ``budget_end_ns``."""
        if now_ns - self.last_accept_ns >= ACCEPT_INTERVAL_NS:
            self.last_accept_ns = now_ns
            self._accept()
        subs = self.subscribers
        if not subs:
            return
        clock = self.clock
        written = self.ring.written
        for sub in list(subs):
            if written - sub.next_row < self.hold_rows:
                continue
            if clock() >= budget_end_ns:
                return
            self._send(sub, written)

    def _accept(self) -> None:
        try:
            conn, _ = self.sock.accept()
        except OSError:  # EAGAIN: nobody waiting
            return
        try:
            allowed = peer_allowed(conn)
        except OSError:
            allowed = False
        if not allowed or len(self.subscribers) >= MAX_SUBSCRIBERS:
            self.refused += 1
            conn.close()
            return
        conn.setblocking(False)
        try:
            conn.send(self.header(), SEND_FLAGS)
        except OSError:
            conn.close()
            return
        self.accepted += 1
        self.subscribers.append(Subscriber(conn, self.ring.written))

    def _send(self, sub: Subscriber, written: int) -> None:
        """Send ``sub`` its pending rows, the newest :data:`MAX_BATCH_ROWS` of them."""
        first = max(sub.next_row, written - MAX_BATCH_ROWS)
        skipped = first - sub.next_row
        count = written - first
        sub.next_row = written
        ring = self.ring
        width, cap = ring.width, ring.capacity
        a = (first % cap) * width
        b = a + count * width
        body = array("d")
        slots = ring.slots
        if b <= len(slots):
            body.extend(slots[a:b])
        else:  # the batch wraps around the ring's end
            body.extend(slots[a:])
            body.extend(slots[:b - len(slots)])
        try:
            sub.conn.send(BATCH_HEADER.pack(first, count) + body.tobytes(), SEND_FLAGS)
        except BlockingIOError:  # its buffer is full: a stalled reader loses this batch
            self._drop(sub, skipped + count)
            return
        except OSError:  # gone (EPIPE, ECONNRESET)
            self._remove(sub)
            return
        self._drop(sub, skipped)
        sub.sent += count
        self.sent += count

    def _drop(self, sub: Subscriber, rows: int) -> None:
        sub.dropped += rows
        self.dropped += rows

    def _remove(self, sub: Subscriber) -> None:
        self.subscribers.remove(sub)
        sub.conn.close()

    def status(self) -> dict[str, Any]:
        """The feed's counters for ``gpcd status``."""
        return {"subscribers": len(self.subscribers), "accepted": self.accepted,
                "refused": self.refused, "rows_sent": self.sent, "rows_dropped": self.dropped}

    def close(self) -> None:
        """Send each subscriber what it has pending, held rows too (one non-blocking attempt:
        the run's last rows, its "stopping" one among them, would otherwise never leave, the
        loop's last slack returning before it publishes), then close."""
        written = self.ring.written
        for sub in list(self.subscribers):
            if written > sub.next_row:
                self._send(sub, written)
        for sub in self.subscribers:
            sub.conn.close()
        self.subscribers.clear()
        close_local(self.sock, self.path)


def decode_batch(message: bytes, width: int) -> tuple[int, array]:
    """A batch message's first row number and its ``count × width`` values (a flat array)."""
    first, count = BATCH_HEADER.unpack_from(message)
    values = array("d")
    values.frombytes(message[BATCH_HEADER.size:BATCH_HEADER.size + 8 * count * width])
    return first, values
