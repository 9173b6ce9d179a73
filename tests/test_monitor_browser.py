"""The live view in a real headless browser (selenium, Debian's chromium and chromium-driver)
against a sim daemon: the plots draw, the readouts follow the stream, pause holds the plots, the
status panel fills, and the page says "no daemon" once the daemon is gone. Without Chromium the
test is skipped, except under CI (CI=true), where a missing browser is a failure."""

from __future__ import annotations

import importlib.util
import math
import threading
import time
from pathlib import Path
from typing import Any

import monitortools as mt
import pytest
from extras import need, need_modules

need_modules("monitor", "aiohttp")

COLOURS = {"theta1": [(31, 119, 180), (255, 127, 14)], "theta1_dot": [(31, 119, 180)],
           "theta2_dot": [(44, 160, 44)], "u": [(214, 39, 40)], "state": [(148, 103, 189)],
           "timing": [(140, 86, 75), (227, 119, 194)]}
"""Each plot's series strokes (monitor.js): their pixels on the canvas show the lines drew."""

PIXELS = """
const out = {};
for (const [id, colours] of Object.entries(arguments[0])) {
  const p = window.gpcdMonitor.plots[id];
  if (!p) { out[id] = [0, 0]; continue; }
  const c = p.u.ctx.canvas;
  const d = p.u.ctx.getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    for (const [r, g, b] of colours) {
      if (d[i + 3] > 200 && Math.abs(d[i] - r) < 8 && Math.abs(d[i + 1] - g) < 8
          && Math.abs(d[i + 2] - b) < 8) { n++; break; }
    }
  }
  out[id] = [p.u.data[0].length, n];
}
return out;
"""
DATA = """
const out = {};
for (const [id, p] of Object.entries(window.gpcdMonitor.plots)) {
  const d = p.u.data;
  const n = d[0].length;
  out[id] = {columns: p.columns,
             points: [n >> 1, n - 1].map((i) => [d[0][i], p.columns.map((c, k) => d[k + 1][i])])};
}
return out;
"""
"""Each plot's series names and, at its middle and last point, t and the series' values."""
STATES = ["disarmed", "idle", "running", "fault", "stopping"]
READOUTS = """
const v = (id) => document.getElementById(id).textContent;
return {cycle: v("v-cycle"), theta1: v("v-theta1"), u: v("v-u"), state: v("v-state"),
        theta2_dot: v("v-theta2_dot"), rows: window.gpcdMonitor.rows};
"""


def need_browser() -> None:
    missing = []
    if not mt.chromium_present():
        missing.append("chromium and chromium-driver (apt-get install chromium chromium-driver)")
    if importlib.util.find_spec("selenium") is None:
        missing.append("selenium (pip install -e '.[test]')")
    need(missing, "the browser test")


class Collector(threading.Thread):
    """A second SSE client on the same monitor: the rows the page is sent, by cycle."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.sse = mt.Sse(url + "api/stream", timeout_s=30)
        self.rows: dict[int, dict[str, Any]] = {}

    def run(self) -> None:
        try:
            for row, _ in self.sse.rows():
                self.rows[row["cycle"]] = row
        except (OSError, ValueError, AttributeError):  # closed under it (http.client's None fp)
            pass


def close(text: str, value: float) -> bool:
    return math.isclose(float(text), value, rel_tol=2e-5, abs_tol=1e-12)


def test_the_page_plots_the_stream_and_follows_the_daemon(tmp_path: Path) -> None:
    need_browser()
    config = mt.sim_config(tmp_path, 0.01)
    with mt.daemon(config) as d, mt.monitor(config) as url, \
            mt.browser(tmp_path / "profile") as b:
        stream = Collector(url)
        stream.start()
        b.get(url)
        mt.wait_until(lambda: b.execute_script("return window.gpcdMonitor.rows") > 60, 20,
                      "60 rows on the page")
        drawn = b.execute_script(PIXELS, COLOURS)
        for plot, (points, pixels) in drawn.items():
            assert points > 50 and pixels > 30, (plot, drawn)
        plotted = b.execute_script(DATA)
        assert sorted(plotted) == sorted(COLOURS), plotted
        for plot, data in plotted.items():  # each plot holds the streamed rows' values
            for t, values in data["points"]:
                row = mt.wait_until(lambda t=t: next(
                    (r for r in list(stream.rows.values()) if r["t"] == t), None), 5,
                    f"the row of t = {t}")
                want = [STATES.index(row[c]) if c == "state" else row[c]
                        for c in data["columns"]]
                assert values == want, (plot, data["columns"], values, row)

        seen = []
        for _ in range(4):  # the readouts are rows of the stream, and move on
            shown = b.execute_script(READOUTS)
            cycle = int(shown["cycle"])
            row = mt.wait_until(lambda c=cycle: stream.rows.get(c), 5, f"cycle {cycle}")
            assert close(shown["theta1"], row["theta1"]), (shown, row)
            assert close(shown["u"], row["u"]) and close(shown["theta2_dot"], row["theta2_dot"])
            assert shown["state"] == row["state"] == "running"
            seen.append(cycle)
            time.sleep(0.3)
        assert seen == sorted(seen) and seen[-1] > seen[0]

        mt.wait_until(lambda: b.find_element("id", "daemon").text.startswith(
            f"daemon pid {d.pid}"), 5, "the daemon's pid")
        assert b.find_element("id", "s-state").text == "running"
        assert b.find_element("id", "s-arming").text == "auto"
        assert b.find_element("id", "s-driver-motor").text == "sim"

        b.find_element("id", "pause").click()
        last_x = "const u = window.gpcdMonitor.plots.theta1.u; return u.data[0][u.data[0].length-1]"
        held = b.execute_script(last_x)
        rows = b.execute_script("return window.gpcdMonitor.rows")
        time.sleep(0.6)
        assert b.execute_script(last_x) == held  # paused: the plots hold
        assert b.execute_script("return window.gpcdMonitor.rows") > rows  # the rows go on
        b.find_element("id", "pause").click()
        mt.wait_until(lambda: b.execute_script(last_x) > held, 3, "the plots to move again")

        d.terminate()
        d.wait(10)
        mt.wait_until(lambda: b.find_element("id", "daemon").text == "no daemon", 5,
                      '"no daemon" on the page')
        stream.sse.close()


def test_a_missing_browser_fails_under_ci_and_skips_elsewhere(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(mt, "chromium_present", lambda: False)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true"):
        need_browser()
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match="chromium"):
        need_browser()


def test_a_missing_module_fails_the_monitor_tests_under_ci_and_skips_them_elsewhere(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true.*gpcd_no_such_module"):
        need_modules("monitor", "gpcd_no_such_module")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match="gpcd_no_such_module"):
        need_modules("monitor", "gpcd_no_such_module")
    need_modules("monitor", "aiohttp")  # present: neither
