"""The daemon's live feed (gpcd.runtime.publish), in-process: what a subscriber receives, that a
stalled one loses rows and nothing else does, the bounds, the wiring in the slack."""

from __future__ import annotations

import json
import socket
import stat
import time
from pathlib import Path

import pytest

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.config import from_mapping
from gpcd.gain import gain_for
from gpcd.runtime import logs, publish
from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.loop import Loop, LoopStats, sleep_then_spin
from gpcd.runtime.publish import MAX_BATCH_ROWS, MAX_SUBSCRIBERS, Publisher, decode_batch
from gpcd.runtime.service import build_service
from gpcd.runtime.telemetry import CsvWriter, TelemetryRing
from gpcd.safety import STATE_NAMES, Supervisor
from gpcd.tools.monitor import feed

FAR = 1 << 62
"""A budget that never ends."""


def put(ring: TelemetryRing, n: int) -> None:
    for _ in range(n):
        i = ring.written
        ring.put(i, i * 1e-3, 1e-3 * i, -2.0 * i, 0.5, 3.0, 0.1, 0.4, 1.5, 60.0, 2, 0,
                 theta1_true=7.0 * i)


def subscribe(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.connect(str(path))
    s.settimeout(2.0)
    return s


def publisher(tmp_path: Path, ring: TelemetryRing, clock: VirtualClock) -> Publisher:
    return Publisher(tmp_path / publish.SOCKET_FILE, ring, clock, 0.001, {"arming": "auto"},
                     lambda: 1_000)


def connected(tmp_path: Path, rows: int, with_truth: bool
              ) -> tuple[VirtualClock, TelemetryRing, Publisher, socket.socket]:
    """A publisher on a ring of ``rows`` rows and one subscriber past its header."""
    clock = VirtualClock(10_000_000_000)
    ring = TelemetryRing(rows, with_truth=with_truth)
    pub = publisher(tmp_path, ring, clock)
    sub = subscribe(tmp_path / publish.SOCKET_FILE)
    pub.publish(clock(), FAR)
    sub.recv(1 << 16)
    return clock, ring, pub, sub


def received_rows(sub: socket.socket, width: int) -> list[list[float]]:
    rows: list[list[float]] = []
    sub.setblocking(False)
    while True:
        try:
            message = sub.recv(1 << 20)
        except BlockingIOError:
            return rows
        if not message:  # the publisher closed
            return rows
        first, values = decode_batch(message, width)
        assert values[0] == first  # the row number: the cycle, in these rings
        rows += [list(values[i:i + width]) for i in range(0, len(values), width)]


def test_a_subscriber_gets_the_header_then_every_row_in_batches(tmp_path: Path) -> None:
    clock = VirtualClock(10_000_000_000)
    ring = TelemetryRing(4096, with_truth=True)
    pub = publisher(tmp_path, ring, clock)
    mode = stat.S_IMODE((tmp_path / publish.SOCKET_FILE).stat().st_mode)
    assert mode == 0o660
    sub = subscribe(tmp_path / publish.SOCKET_FILE)
    pub.publish(clock(), FAR)  # the accept
    header = json.loads(sub.recv(1 << 16))
    assert header["columns"] == list(ring.columns) and header["period_s"] == 0.001
    assert header["arming"] == "auto" and pub.hold_rows == 5
    assert isinstance(header["t0_monotonic_ns"], int)
    for _ in range(52):  # 1 kHz for 52 ms: batches of 5 rows
        put(ring, 1)
        clock.advance(1_000_000)
        pub.publish(clock(), FAR)
    rows = received_rows(sub, ring.width)
    assert len(rows) == 50  # the last two held for a fuller batch
    assert rows == [ring.row(n) for n in range(len(rows))]
    assert pub.status()["subscribers"] == 1 and pub.dropped == 0
    pub.close()
    assert not (tmp_path / publish.SOCKET_FILE).exists()
    rows += received_rows(sub, ring.width)  # the held two, sent by close
    assert rows == [ring.row(n) for n in range(52)]


def test_a_stalled_subscriber_loses_rows_and_the_csv_none(
        tmp_path: Path) -> None:
    clock = VirtualClock(10_000_000_000)
    ring = TelemetryRing(1 << 16, with_truth=False)
    writer = CsvWriter(tmp_path / "t.csv", ring)
    pub = publisher(tmp_path, ring, clock)
    stalled = subscribe(tmp_path / publish.SOCKET_FILE)  # never reads
    pub.publish(clock(), FAR)
    for _ in range(400):  # a blocking send would hang here once its buffer is full
        put(ring, MAX_BATCH_ROWS)
        clock.advance(20_000_000)
        writer.drain()
        pub.publish(clock(), FAR)
    writer.close()
    total = ring.written
    assert pub.subscribers and pub.dropped > total // 2  # its buffer filled, then batches fell
    assert pub.sent + pub.dropped == total
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert [int(line.split(",")[0]) for line in lines[1:]] == list(range(total))
    stalled.close()
    pub.close()


def test_a_subscriber_far_behind_skips_to_the_newest_rows(tmp_path: Path) -> None:
    clock, ring, pub, sub = connected(tmp_path, 4096, False)
    put(ring, 1000)  # the slack starved for a second, say
    clock.advance(1_000_000_000)
    pub.publish(clock(), FAR)
    rows = received_rows(sub, ring.width)
    assert [r[0] for r in rows] == list(range(1000 - MAX_BATCH_ROWS, 1000))
    assert pub.dropped == 1000 - MAX_BATCH_ROWS
    pub.close()


def test_subscribers_are_bounded_and_a_gone_one_is_forgotten(tmp_path: Path) -> None:
    clock = VirtualClock(10_000_000_000)
    ring = TelemetryRing(4096, with_truth=False)
    pub = publisher(tmp_path, ring, clock)
    subs = []
    for _ in range(MAX_SUBSCRIBERS + 1):
        subs.append(subscribe(tmp_path / publish.SOCKET_FILE))
        clock.advance(publish.ACCEPT_INTERVAL_NS)
        pub.publish(clock(), FAR)
    assert len(pub.subscribers) == MAX_SUBSCRIBERS and pub.refused == 1
    assert subs[-1].recv(1 << 16) == b""  # closed at once
    subs[0].close()
    put(ring, 10)
    clock.advance(publish.HOLD_NS)
    pub.publish(clock(), FAR)
    assert len(pub.subscribers) == MAX_SUBSCRIBERS - 1
    pub.close()


def test_no_send_once_the_budget_is_spent(tmp_path: Path) -> None:
    clock, ring, pub, sub = connected(tmp_path, 4096, False)
    put(ring, 10)
    clock.advance(publish.HOLD_NS)
    pub.publish(clock(), clock())  # the slice's budget ends now
    assert received_rows(sub, ring.width) == [] and pub.sent == 0
    pub.publish(clock(), FAR)
    assert len(received_rows(sub, ring.width)) == 10
    pub.close()


def test_the_monitor_decodes_rows_as_the_csv_names_them() -> None:
    assert feed.STATE_NAMES == STATE_NAMES
    ring = TelemetryRing(16, with_truth=True)
    put(ring, 3)
    row = feed.to_row(list(ring.columns), ring.row(2), 0)
    assert row["cycle"] == 2 and row["state"] == "running" and row["theta1_true"] == 14.0
    assert set(row) == set(ring.columns)
    assert feed.stride(0.001, 50) == 20 and feed.stride(0.01, 50) == 2
    assert feed.stride(0.01, 1000) == 1


def test_the_daemons_service_feeds_a_stalled_subscriber_and_loses_no_csv_row(
        tmp_path: Path) -> None:
    """The real wiring (build_service) on sim drivers at 1 kHz for 1.5 s, a subscriber that
    never reads: every cycle is in the CSV, the feed counted its drops."""
    config = from_mapping({"controller": {"period_s": 0.001, "horizon": 400}}, "<monitor>")
    clock = time.monotonic_ns
    drivers = build_all(DriverContext.from_config(config, clock))
    stats = LoopStats(1_000_000)
    service = build_service(config, drivers, Supervisor(armed=True), clock,
                            gain=gain_for(config), telemetry_path=tmp_path / "t.csv",
                            socket_path=tmp_path / "control.sock", state_dir=None,
                            log=logs.silent(), stats=stats, end_ns=clock() + 1_500_000_000)
    stalled = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    stalled.connect(str(tmp_path / publish.SOCKET_FILE))
    loop = Loop(1_000_000, clock, sleep_then_spin(clock), stats, service.on_overrun)
    try:
        loop.run(service)
    finally:
        service.close()
        stalled.close()
    pub = service.scheduler.publisher
    assert pub is not None and pub.accepted == 1
    assert pub.dropped > 0 and pub.sent > 0
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert [int(line.split(",")[0]) for line in lines[1:]] == list(range(stats.cycles))
    status = service.requests.status()["monitor"]
    assert status["rows_dropped"] == pub.dropped


@pytest.mark.parametrize("with_truth", [False, True])
def test_a_batch_across_the_rings_end_keeps_its_order(tmp_path: Path, with_truth: bool) -> None:
    clock, ring, pub, sub = connected(tmp_path, 100, with_truth)
    put(ring, 90)
    clock.advance(publish.HOLD_NS)
    pub.publish(clock(), FAR)
    put(ring, 30)  # rows 90..119: slots 90..99 then 0..19
    clock.advance(publish.HOLD_NS)
    pub.publish(clock(), FAR)
    rows = received_rows(sub, ring.width)
    assert [r[0] for r in rows] == list(range(120))
    assert rows[-30:] == [ring.row(n) for n in range(90, 120)]
    pub.close()
