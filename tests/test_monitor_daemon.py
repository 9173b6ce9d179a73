"""``gpcd monitor`` against a real sim daemon, both as processes: the stream is the CSV's rows of
the same cycles, and it survives a daemon restart."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import monitortools as mt
from extras import need_modules

from gpcd.runtime.telemetry import INT_COLUMNS

need_modules("monitor", "aiohttp")


def test_stream_rows_are_the_csv_rows_of_the_same_cycles(tmp_path: Path) -> None:
    config = mt.sim_config(tmp_path, 0.01)
    with mt.daemon(config), mt.monitor(config, "--rate", "1000") as url:
        sse = mt.Sse(url + "api/stream")
        rows = sse.take(150)  # 100 Hz at up to 1000 rows/s: every cycle
        sse.close()
    csv = mt.csv_rows(tmp_path / "telemetry.csv")
    cycles = [r["cycle"] for r in rows]
    assert cycles == list(range(cycles[0], cycles[0] + 150))
    for row in rows:
        line = csv[row["cycle"]]
        assert list(row) == list(line)  # the CSV's columns, in its order
        for name, value in row.items():
            if name in INT_COLUMNS:  # counters exactly, as integers (JSON 3, not 3.0)
                assert type(value) is int and str(value) == line[name], (name, row["cycle"])
            elif isinstance(value, str):
                assert value == line[name], (name, row["cycle"])
            else:
                assert math.isclose(value, float(line[name]), rel_tol=1e-8, abs_tol=1e-300), (
                    name, row["cycle"])


def test_the_runs_last_row_reaches_the_stream(tmp_path: Path) -> None:
    """Its "stopping" row, written after the loop's last slack: the feed's close sends it."""
    config = mt.sim_config(tmp_path, 0.01)
    rows: list[dict[str, Any]] = []
    with mt.monitor(config, "--rate", "1000") as url:
        sse = mt.Sse(url + "api/stream", timeout_s=20)
        def read() -> None:
            try:
                rows.extend(r for r, _ in sse.rows())
            except (OSError, ValueError, AttributeError):  # closed under it (http.client's None fp)
                pass

        reader = threading.Thread(target=read, daemon=True)
        with mt.daemon(config) as d:
            reader.start()
            mt.wait_until(lambda: len(rows) > 20, 10, "rows on the stream")
            d.terminate()
            d.wait(10)
        mt.wait_until(lambda: mt.get_json(url + "api/info")["connected"] is False, 5,
                      "the monitor to see the daemon gone")
        time.sleep(0.2)
        sse.close()
    csv = mt.csv_rows(tmp_path / "telemetry.csv")
    last = csv[max(csv)]
    assert last["state"] == "stopping"
    assert rows[-1]["cycle"] == int(last["cycle"]) and rows[-1]["state"] == "stopping", (
        rows[-3:], last)


def test_the_monitor_reconnects_across_a_daemon_restart(tmp_path: Path) -> None:
    config = mt.sim_config(tmp_path, 0.01)
    with mt.monitor(config) as url:
        assert mt.get_json(url + "api/status") == {"state": "not running"}
        sse = mt.Sse(url + "api/stream", timeout_s=20)
        with mt.daemon(config) as first:
            before = sse.take(5)
            pid1 = mt.get_json(url + "api/status")["pid"]
            assert pid1 == first.pid
        mt.wait_until(lambda: mt.get_json(url + "api/status") == {"state": "not running"},
                      5, "no daemon")
        assert mt.get_json(url + "api/info")["connected"] is False
        time.sleep(0.3)
        with mt.daemon(config) as second:
            after = sse.take(1)
            while after[-1]["cycle"] >= before[-1]["cycle"]:  # the first daemon's, still queued
                before = after
                after = sse.take(1)
            after += sse.take(4)
            assert mt.get_json(url + "api/status")["pid"] == second.pid
            assert mt.get_json(url + "api/info")["connected"] is True
        sse.close()
    cycles = [r["cycle"] for r in after]  # the new daemon's cycles, from 0
    assert cycles == sorted(cycles) and cycles[0] < 300 and after[0]["t"] < 3.0, after
