"""The live view's benchmark (issue 12): end-to-end latency from a cycle's deadline to its row's
arrival, and the daemon's wake latency with and without the monitor attached.

Run from the checkout: ``.venv/bin/python tests/bench/monitor_latency.py [--seconds 10]
[--no-browser] [--json]``.

For 100 Hz and 1 kHz: a sim daemon (``gpcd start``) and ``gpcd monitor`` (its default 50 rows/s)
as processes; the latency of each row is its arrival (an SSE client here, and the page in
headless Chromium: ``performance.timeOrigin + now()`` as each event is parsed) minus its cycle's
deadline (the feed's ``t0_monotonic_ns`` + ``t``), p50/p99 [ms]. Then
:func:`gpcd.tools.monitor.jitter.measure`: bare loop, daemon, daemon with the monitor and a
stream client attached, interleaved in one run; wake latency p50/p99 [µs].
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
import monitortools as mt  # noqa: E402

from gpcd.config import from_mapping  # noqa: E402
from gpcd.tools.monitor import jitter  # noqa: E402


def p50_p99(ms: list[float]) -> dict[str, float | int | None]:
    if not ms:
        return {"rows": 0, "p50_ms": None, "p99_ms": None}
    p50, p99 = np.percentile(ms, [50, 99])
    return {"rows": len(ms), "p50_ms": round(float(p50), 2), "p99_ms": round(float(p99), 2)}


def latency(period_s: float, seconds: float, browser: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="gpcd-monbench-") as tmp:
        folder = Path(tmp)
        config = mt.sim_config(folder, period_s)
        with mt.daemon(config), mt.monitor(config) as url:
            info = mt.wait_until(lambda: (i := mt.get_json(url + "api/info"))["connected"]
                                 and i, 10, "the feed")
            t0 = info["t0_monotonic_ns"]
            sse_ms: list[float] = []
            rows_t: dict[int, float] = {}
            sse = mt.Sse(url + "api/stream", timeout_s=30)
            end = time.monotonic() + seconds

            def read() -> None:
                for row, arrived in sse.rows():
                    rows_t[row["cycle"]] = row["t"]
                    sse_ms.append((arrived - t0 - row["t"] * 1e9) * 1e-6)
                    if time.monotonic() > end:
                        return

            reader = threading.Thread(target=read, daemon=True)
            reader.start()
            page_ms: list[float] = []
            if browser:
                with mt.browser(folder / "profile") as b:
                    b.get(url)
                    time.sleep(max(0.0, end - time.monotonic()))
                    arrivals = b.execute_script("return window.gpcdMonitor.arrivals")
                    wall_minus_mono = time.time_ns() - time.monotonic_ns()
                    for cycle, wall_ms in arrivals[5:]:  # the first: the page's start-up
                        t = rows_t.get(cycle, cycle * period_s)
                        deadline_wall_ms = (t0 + t * 1e9 + wall_minus_mono) * 1e-6
                        page_ms.append(wall_ms - deadline_wall_ms)
            reader.join(seconds + 5)
            sse.close()
    return {"period_s": period_s, "sse": p50_p99(sse_ms[5:]),
            "browser": p50_p99(page_ms) if browser else None}


def wake(period_s: float, seconds: float) -> dict[str, Any]:
    config = from_mapping({"controller": {"period_s": 0.001, "horizon": 400}}, "<bench>")
    with tempfile.TemporaryDirectory(prefix="gpcd-monjit-") as tmp:
        quiet, watched = Path(tmp) / "quiet", Path(tmp) / "watched"
        quiet.mkdir()
        watched.mkdir()
        with mt.monitor(None, "--runtime-dir", str(watched)) as url, mt.consumer(url):
            return jitter.measure(config, period_s, seconds, quiet, watched)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="per measurement [s]")
    ap.add_argument("--no-browser", action="store_true", help="the SSE client only")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    report = {"latency": [latency(p, args.seconds, not args.no_browser) for p in (0.01, 0.001)],
              "wake": [wake(p, args.seconds) for p in (0.01, 0.001)]}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("deadline -> arrival at 50 rows/s     rows   p50 [ms]  p99 [ms]")
    for r in report["latency"]:
        for client in ("sse", "browser"):
            x = r[client]
            if x is not None:
                print(f"  {1 / r['period_s']:>5.0f} Hz  {client:<8}              {x['rows']:>5}"
                      f"  {x['p50_ms']!s:>8}  {x['p99_ms']!s:>8}")
    print("wake latency [us]        bare p50/p99   daemon p50/p99   + monitor p50/p99  rows sent"
          " / dropped")
    for w in report["wake"]:
        cells = [f"{w[k]['wake_latency_us']['p50']}/{w[k]['wake_latency_us']['p99']}"
                 for k in jitter.KINDS]
        f = w["monitored"]["feed"]
        print(f"  {1 / w['period_s']:>5.0f} Hz              {cells[0]:>12}   {cells[1]:>14}"
              f"   {cells[2]:>17}  {f['rows_sent']} / {f['rows_dropped']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
