"""The monitor's side of the daemon's live feed (:mod:`gpcd.runtime.publish`): connect, decode,
decimate, and hand rows on; reconnect forever, so a daemon restart is a gap, not an end, and a
malformed message costs its connection (one stderr line), not the feed."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gpcd.runtime.publish import decode_batch
from gpcd.runtime.telemetry import INT_COLUMNS

RECONNECT_S = 0.05
"""Pause between connection attempts while no daemon serves the feed [s]."""
MAX_MESSAGE = 1 << 20
"""Receive buffer for one message [bytes]: a batch is 12 + 8·128·width bytes."""
STATE_NAMES = ("disarmed", "idle", "running", "fault", "stopping")
"""The state codes of the ``state`` column (:data:`gpcd.safety.STATE_NAMES`, repeated so the
monitor does not import the numerics; a test checks they agree)."""

Row = dict[str, Any]


def stride(period_s: float, rate: float) -> int:
    """Every how many cycles a row goes on, so at most ``rate`` rows/s leave [cycles]."""
    return max(1, math.ceil(1.0 / (rate * period_s) - 1e-9))


def to_row(columns: list[str], values: Any, offset: int) -> Row:
    """One row as the CSV names it: the state by name, counters as integers, a non-finite
    value as None (JSON has no NaN)."""
    row: Row = {}
    for j, name in enumerate(columns):
        v = values[offset + j]
        if name == "state":
            code = int(v)
            row[name] = STATE_NAMES[code] if 0 <= code < len(STATE_NAMES) else code
        elif name in INT_COLUMNS:
            row[name] = int(v)
        else:
            row[name] = v if math.isfinite(v) else None
    return row


class Feed:
    """Reads ``path`` (the daemon's ``monitor.sock``) until :meth:`run` is cancelled.

    ``on_rows`` gets each batch's rows kept by the decimation (cycle numbers that are multiples
    of :func:`stride`), ``on_header`` the daemon's header at each connection and None at each
    loss of it.
    """

    def __init__(self, path: Path, rate: float, on_rows: Callable[[list[Row]], None],
                 on_header: Callable[[dict[str, Any] | None], None]) -> None:
        self.path = path
        self.rate = rate
        self.on_rows = on_rows
        self.on_header = on_header
        self.connections = 0
        self.last_error: str | None = None
        """The malformed message last logged (:meth:`_malformed`); None once a batch decodes."""

    async def run(self) -> None:
        while True:
            try:
                await self._session()
            except OSError:  # no daemon, refused, gone: the usual gap, said by /api/info
                pass
            except Exception as exc:  # a malformed message: drop this connection, not the feed
                self._malformed(exc)
            await asyncio.sleep(RECONNECT_S)

    def _malformed(self, exc: Exception) -> None:
        """One stderr line per kind of malformed message until a batch decodes again, so a
        daemon that keeps sending it does not flood the log at each reconnect."""
        text = f"{type(exc).__name__}: {exc}"
        if text != self.last_error:
            self.last_error = text
            print(f"gpcd monitor: dropped the feed's connection on a malformed message ({text}); "
                  "reconnecting", file=sys.stderr, flush=True)

    async def _session(self) -> None:
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        sock.setblocking(False)
        try:
            await loop.sock_connect(sock, str(self.path))
            message = await loop.sock_recv(sock, MAX_MESSAGE)
            if not message:
                return
            header = json.loads(message)
            columns: list[str] = list(header["columns"])
            width = len(columns)
            every = stride(float(header["period_s"]), self.rate)
            cycle = columns.index("cycle")
            self.connections += 1
            self.on_header(header)
            try:
                while message := await loop.sock_recv(sock, MAX_MESSAGE):
                    _, values = decode_batch(message, width)
                    rows = [to_row(columns, values, i)
                            for i in range(0, len(values) - width + 1, width)
                            if int(values[i + cycle]) % every == 0]
                    self.last_error = None
                    if rows:
                        self.on_rows(rows)
            finally:
                self.on_header(None)
        finally:
            sock.close()
