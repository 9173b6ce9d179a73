"""``gpcd monitor``'s HTTP contract in-process (aiohttp's test server), against an in-process
feed (gpcd.runtime.publish) and control socket; and its command line's refusals."""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from extras import need_modules

need_modules("monitor", "aiohttp")
from aiohttp.test_utils import TestClient, TestServer  # noqa: E402

from gpcd.runtime import publish  # noqa: E402
from gpcd.runtime.control_socket import ControlServer  # noqa: E402
from gpcd.runtime.publish import Publisher  # noqa: E402
from gpcd.runtime.telemetry import TelemetryRing  # noqa: E402
from gpcd.tools.monitor.server import make_app  # noqa: E402

PERIOD_S = 0.001


class FakeDaemon:
    """A ring put at 1 kHz and published each millisecond, and a control socket answering
    status, both in the test's event loop."""

    def __init__(self, run: Path, pid: int = 4242) -> None:
        self.ring = TelemetryRing(8192, with_truth=True)
        self.clock_ns = 10_000_000_000
        self.pub = Publisher(run / publish.SOCKET_FILE, self.ring, lambda: self.clock_ns,
                             PERIOD_S, {"u_max_nm": 2.5, "arming": "manual"},
                             lambda: 10_000_000_000)
        self.control = ControlServer(run / "control.sock",
                                     lambda r: {"ok": True, "state": "idle", "pid": pid})
        self.task = asyncio.create_task(self._run())

    async def _run(self) -> None:
        while True:
            n = self.ring.written
            self.ring.put(n, n * PERIOD_S, 1e-4 * n, -1e-3 * n, 0.0, 0.5 * n, 0.01, 0.04,
                          2.0, 50.0, 1, 0, theta1_true=2e-4 * n)
            self.clock_ns += 1_000_000
            self.pub.publish(self.clock_ns, 1 << 62)
            self.control.serve_once(self.clock_ns)
            await asyncio.sleep(PERIOD_S)

    async def close(self) -> None:
        self.task.cancel()
        await asyncio.gather(self.task, return_exceptions=True)
        self.pub.close()
        self.control.close()


def run_with_client(tmp_path: Path, body: Callable[[TestClient, Path], Awaitable[None]],
                    rate: float = 50.0) -> None:
    async def main() -> None:
        run = tmp_path / "run"
        run.mkdir(exist_ok=True)
        async with TestClient(TestServer(make_app(run, rate))) as client:
            await body(client, run)

    asyncio.run(asyncio.wait_for(main(), 30))


async def sse_rows(client: TestClient, n: int) -> list[dict[str, Any]]:
    resp = await client.get("/api/stream")
    assert resp.status == 200 and resp.headers["Content-Type"] == "text/event-stream"
    rows: list[dict[str, Any]] = []
    async for line in resp.content:
        if line.startswith(b"data: "):
            rows.append(json.loads(line[6:]))
            if len(rows) == n:
                break
    resp.close()
    return rows


async def wait_connected(client: TestClient, connected: bool) -> dict[str, Any]:
    for _ in range(200):
        info: dict[str, Any] = await (await client.get("/api/info")).json()
        if info["connected"] == connected:
            return info
        await asyncio.sleep(0.02)
    raise AssertionError(f"the monitor never saw connected={connected}")


def test_without_a_daemon_status_says_not_running_and_the_page_is_served(
        tmp_path: Path) -> None:
    async def body(client: TestClient, run: Path) -> None:
        assert await (await client.get("/api/status")).json() == {"state": "not running"}
        assert (await (await client.get("/api/info")).json()) == {"connected": False,
                                                                   "stream_dropped": 0}
        page = await (await client.get("/")).text()
        assert "/static/uPlot.iife.min.js" in page and 'id="v-theta1"' in page
        js = await client.get("/static/uPlot.iife.min.js")
        assert js.status == 200 and "uPlot" in await js.text()
        assert (await client.get("/static/uPlot.LICENSE")).status == 200

    run_with_client(tmp_path, body)


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH"])
def test_every_write_method_is_refused(tmp_path: Path, method: str) -> None:
    async def body(client: TestClient, run: Path) -> None:
        for path in ("/", "/api/status", "/api/stream", "/api/arm"):
            assert (await client.request(method, path)).status == 405

    run_with_client(tmp_path, body)


def test_a_foreign_host_header_is_refused(tmp_path: Path) -> None:
    """A page elsewhere, its DNS name rebound to 127.0.0.1, gets nothing."""

    async def body(client: TestClient, run: Path) -> None:
        assert (await client.get("/api/status", headers={"Host": "evil.example:8765"})
                ).status == 403
        for host in ("localhost:8765", "127.0.0.1:8765", "[::1]:8765"):
            assert (await client.get("/api/status", headers={"Host": host})).status == 200

    run_with_client(tmp_path, body)


def test_status_is_the_daemons_answer_and_the_stream_its_rows_decimated(
        tmp_path: Path) -> None:
    async def body(client: TestClient, run: Path) -> None:
        daemon = FakeDaemon(run)
        try:
            info = await wait_connected(client, True)
            assert info["u_max_nm"] == 2.5 and info["columns"] == list(daemon.ring.columns)
            assert await (await client.get("/api/status")).json() == {"state": "idle",
                                                                       "pid": 4242}
            rows = await sse_rows(client, 12)
        finally:
            await daemon.close()
        assert all(list(r) == list(daemon.ring.columns) for r in rows)
        cycles = [r["cycle"] for r in rows]
        assert all(c % 20 == 0 for c in cycles)  # 1 kHz at 50 rows/s: every 20th cycle
        assert cycles == list(range(cycles[0], cycles[0] + 20 * len(cycles), 20))
        columns = daemon.ring.columns
        for r in rows:
            ring_row = daemon.ring.row(r["cycle"])
            assert r["theta1"] == ring_row[columns.index("theta1")]
            assert r["theta1_true"] == ring_row[columns.index("theta1_true")]
            assert r["state"] == "idle"

    run_with_client(tmp_path, body)


def test_the_stream_goes_on_across_a_daemon_restart(tmp_path: Path) -> None:
    async def body(client: TestClient, run: Path) -> None:
        resp = await client.get("/api/stream")
        lines = resp.content
        daemon = FakeDaemon(run)
        try:
            await wait_connected(client, True)
            first = await _next_row(lines)
        finally:
            await daemon.close()
        await wait_connected(client, False)
        assert await (await client.get("/api/status")).json() == {"state": "not running"}
        daemon = FakeDaemon(run, pid=4343)  # a new daemon: cycles from 0 again
        try:
            await wait_connected(client, True)
            row = await _next_row(lines)
            while row["cycle"] > 1000:  # rows the first daemon sent still on their way
                row = await _next_row(lines)
            assert (await (await client.get("/api/status")).json())["pid"] == 4343
        finally:
            await daemon.close()
        resp.close()
        assert first["cycle"] >= 0 and row["cycle"] < 1000

    run_with_client(tmp_path, body, rate=1000.0)


async def _next_row(lines: Any) -> dict[str, Any]:
    async for line in lines:
        if line.startswith(b"data: "):
            return dict(json.loads(line[6:]))
    raise AssertionError("the stream ended")


@pytest.mark.parametrize("argv, message", [
    (["--listen", "0.0.0.0:8765"], "--listen 0.0.0.0:8765: not a loopback address"),
    (["--listen", "192.168.1.5:80"], "not a loopback address"),
    (["--listen", "localhost"], "--listen localhost: expected HOST:PORT"),
    (["--listen", "127.0.0.1:99999"], "expected HOST:PORT"),
    (["--rate", "0"], "--rate: must be a positive number, not 0"),
    (["--rate", "5000"], "--rate 5000: at most 1000 rows/s"),
    (["--runtime-dir", "/tmp/x", "--config", "y.yaml"], "exclude each other"),
])
def test_bad_flags_are_one_line_errors(cli: Any, argv: list[str], message: str) -> None:
    r = cli(["monitor", *argv])
    assert r.status == 2, r
    assert r.err.count("\n") == 1 and r.err.startswith("gpcd monitor: error: ")
    assert message in r.err


def test_a_slow_stream_client_loses_its_oldest_rows_not_the_others(tmp_path: Path) -> None:
    from gpcd.tools.monitor.server import CLIENT_QUEUE, Hub

    async def main() -> None:
        hub = Hub(tmp_path, 50.0)
        slow: asyncio.Queue[dict[str, Any]] = asyncio.Queue(CLIENT_QUEUE)
        hub.clients.add(slow)
        hub.publish([{"cycle": n} for n in range(CLIENT_QUEUE + 10)])
        assert hub.dropped == 10 and slow.qsize() == CLIENT_QUEUE
        assert slow.get_nowait() == {"cycle": 10}  # the newest kept

    asyncio.run(main())


def test_a_malformed_message_costs_its_connection_not_the_feed(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A fake monitor.sock: a short batch (struct.error), then a header whose columns are not a
    list (TypeError), then a good header and batch. The feed logs each once and reconnects."""
    from array import array

    from gpcd.tools.monitor.feed import Feed, Row

    columns = ["cycle", "t", "theta1"]
    good = json.dumps({"columns": columns, "period_s": 0.01}).encode()
    batch = publish.BATCH_HEADER.pack(0, 2) + array("d", [0, 0.0, 0.1, 1, 0.01, 0.2]).tobytes()
    sessions = [[good, b"\x01\x02\x03"], [json.dumps({"columns": 5, "period_s": 0.01}).encode()],
                [good, batch]]

    async def main() -> list[Row]:
        loop = asyncio.get_running_loop()
        server = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        server.bind(str(tmp_path / publish.SOCKET_FILE))
        server.listen(1)
        server.setblocking(False)
        got: list[Row] = []
        feed = Feed(tmp_path / publish.SOCKET_FILE, 1000.0, got.extend, lambda h: None)
        task = asyncio.create_task(feed.run())
        kept = []
        try:
            for messages in sessions:
                conn, _ = await loop.sock_accept(server)
                for m in messages:
                    await loop.sock_sendall(conn, m)
                kept.append(conn)
            for _ in range(200):
                if got:
                    break
                await asyncio.sleep(0.01)
            assert not task.done()
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            for conn in kept:
                conn.close()
            server.close()
        assert feed.connections == 2  # the two good headers
        return got

    rows = asyncio.run(asyncio.wait_for(main(), 10))
    assert rows == [{"cycle": 0, "t": 0.0, "theta1": 0.1}, {"cycle": 1, "t": 0.01, "theta1": 0.2}]
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines
    assert "error: unpack_from requires" in lines[0] and "TypeError" in lines[1], lines
    assert all(line.startswith("gpcd monitor: dropped the feed's connection") for line in lines)
