"""``gpcd monitor``'s web server (aiohttp): the page, the daemon's status, its rows as SSE.

HTTP contract (read-only; any method but GET and HEAD is 405):

``/``
    the page (``static/index.html``, uPlot vendored beside it: the rig has no internet).
``/api/status``
    the JSON of ``gpcd status --json``: the daemon's answer, or ``{"state": "not running"}``.
``/api/info``
    the feed's header while connected (columns, period, torque limit, arming, the clock of
    ``t``), ``connected``, and ``stream_dropped``: rows a slow SSE client did not get.
``/api/stream``
    Server-Sent Events, one JSON object per event, keyed by the telemetry CSV's column names,
    at most ``rate`` rows/s (:func:`gpcd.tools.monitor.feed.stride`).

A request whose ``Host`` is not a loopback name is refused (403): a page elsewhere cannot
reach the monitor through a DNS name rebound to 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

from aiohttp import web

from gpcd.runtime import control_socket
from gpcd.runtime.control_socket import ControlError, NoDaemon
from gpcd.runtime.publish import SOCKET_FILE as FEED_FILE
from gpcd.tools.monitor.feed import Feed, Row
from gpcd.tools.monitor.hosts import host_name, loopback_host

STATIC = Path(__file__).parent / "static"
CLIENT_QUEUE = 256
"""Rows waiting for one slow SSE client; past it, its oldest are dropped."""
KEEPALIVE_S = 10.0
"""An SSE comment this often when no row comes (no daemon): proxies keep the stream open [s]."""
STATUS_TIMEOUT_S = 1.0
"""How long ``/api/status`` waits for the daemon's answer [s]."""
SHUTDOWN_S = 0.5
"""On SIGTERM, open streams get this long before they are cut [s]."""
READ_ONLY = frozenset({"GET", "HEAD"})


class Hub:
    """The one feed connection, fanned out to every SSE client's bounded queue."""

    def __init__(self, runtime_dir: Path, rate: float) -> None:
        self.runtime_dir = runtime_dir
        self.header: dict[str, Any] | None = None
        self.clients: set[asyncio.Queue[Row]] = set()
        self.dropped = 0
        """Rows dropped from a full client queue (a slow SSE client)."""
        self.feed = Feed(runtime_dir / FEED_FILE, rate, self.publish, self.connected)

    def connected(self, header: dict[str, Any] | None) -> None:
        self.header = header

    def publish(self, rows: list[Row]) -> None:
        for q in self.clients:
            for row in rows:
                if q.full():
                    q.get_nowait()
                    self.dropped += 1
                q.put_nowait(row)


@web.middleware
async def guard(request: web.Request,
                handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
                ) -> web.StreamResponse:
    """Read-only, and only for a loopback ``Host``."""
    req = request
    if req.method not in READ_ONLY:
        raise web.HTTPMethodNotAllowed(req.method, sorted(READ_ONLY),
                                       text="gpcd monitor is read-only\n")
    if not loopback_host(host_name(req.headers.get("Host", ""))):
        raise web.HTTPForbidden(text="gpcd monitor answers only a loopback Host (use an SSH "
                                     "tunnel: ssh -L 8765:127.0.0.1:8765 rig)\n")
    return await handler(req)


def make_app(runtime_dir: Path, rate: float) -> web.Application:
    """The monitor's application for the daemon on ``runtime_dir``; its feed task runs while
    the application does."""
    hub = Hub(runtime_dir, rate)
    app = web.Application(middlewares=[guard])

    async def feed_task(app: web.Application) -> AsyncIterator[None]:
        task = asyncio.create_task(hub.feed.run())
        yield
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    app.cleanup_ctx.append(feed_task)

    async def page(req: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def status(req: web.Request) -> web.Response:
        try:
            answer = await asyncio.to_thread(control_socket.request,
                                             runtime_dir / "control.sock", "status",
                                             STATUS_TIMEOUT_S)
        except NoDaemon:
            return web.json_response({"state": "not running"})
        except ControlError as exc:
            return web.json_response({"state": "unreachable", "error": str(exc)}, status=502)
        answer.pop("ok", None)
        return web.json_response(answer)

    async def info(req: web.Request) -> web.Response:
        header = hub.header
        return web.json_response({"connected": header is not None,
                                  "stream_dropped": hub.dropped, **(header or {})})

    async def stream(req: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                           "Cache-Control": "no-cache"})
        await resp.prepare(req)
        q: asyncio.Queue[Row] = asyncio.Queue(CLIENT_QUEUE)
        hub.clients.add(q)
        try:
            await resp.write(b": gpcd monitor\n\n")
            while True:
                try:
                    row = await asyncio.wait_for(q.get(), KEEPALIVE_S)
                except asyncio.TimeoutError:
                    await resp.write(b": keepalive\n\n")
                    continue
                chunk = [row]
                while not q.empty():
                    chunk.append(q.get_nowait())
                await resp.write(b"".join(b"data: " + json.dumps(r).encode() + b"\n\n"
                                          for r in chunk))
        except (ConnectionResetError, ConnectionError):
            pass
        finally:
            hub.clients.discard(q)
        return resp

    app.router.add_get("/", page)
    app.router.add_get("/api/status", status)
    app.router.add_get("/api/info", info)
    app.router.add_get("/api/stream", stream)
    app.router.add_static("/static/", STATIC)
    return app


def serve(runtime_dir: Path, host: str, port: int, rate: float,
          ready: Callable[[str], None]) -> None:
    """Serve until SIGINT or SIGTERM; ``ready`` gets the page's URL once it listens (``port``
    0: a free port, named in the URL). A port that cannot be bound raises OSError."""
    asyncio.run(_serve(make_app(runtime_dir, rate), host, port, ready))


async def _serve(app: web.Application, host: str, port: int,
                 ready: Callable[[str], None]) -> None:
    runner = web.AppRunner(app, access_log=None, handle_signals=False,
                           shutdown_timeout=SHUTDOWN_S)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port, reuse_address=True)
        await site.start()
        bound = runner.addresses[0][1]
        shown = f"[{host}]" if ":" in host else host
        ready(f"http://{shown}:{bound}/")
        done = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, done.set)
        await done.wait()
    finally:
        await runner.cleanup()
