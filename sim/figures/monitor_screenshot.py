"""README figure: the live view (``gpcd monitor``) on a sim run, by the tests' headless Chromium.

    python -m sim.figures.monitor_screenshot

starts a sim daemon (100 Hz, realistic sensors, 3° initial tilt, pushes of 0.5 N m for 0.1 s at
3 s and 6.5 s) and ``gpcd monitor`` on it, opens the page in headless Chromium (selenium, Debian's
``chromium`` and ``chromium-driver``), lets 9 s of the run fill the window and writes
``sim/figures/monitor.png``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FIGURES = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "tests"))

import monitortools as mt  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="gpcd-shot-") as tmp:
        folder = Path(tmp)
        pushes = [{"kind": "impulse", "start_s": t, "duration_s": 0.1, "torque_nm": 0.5}
                  for t in (3.0, 6.5)]
        config = mt.sim_config(folder, 0.01, sensors="realistic", disturbances=pushes)
        with mt.daemon(config), mt.monitor(config) as url, \
                mt.browser(folder / "profile", 1400, 860) as b:
            b.get(url)
            mt.wait_until(lambda: b.execute_script("return window.gpcdMonitor.rows") > 10,
                          20, "rows on the page")
            time.sleep(9.0)
            b.save_screenshot(str(FIGURES / "monitor.png"))
    print(FIGURES / "monitor.png")


if __name__ == "__main__":
    main()
