"""CI timing: the daemon's jitter with ``gpcd monitor`` attached (at its default rate, a client
on its stream) stays within test_timing.py's criterion against a bare loop measured in the same
run: p99 ≤ 2·p99_bare + 50 µs, late share ≤ late_bare + 0.5 %."""

from __future__ import annotations

from pathlib import Path

import monitortools as mt
from extras import need_modules

need_modules("monitor", "aiohttp")

from gpcd.config import from_mapping  # noqa: E402
from gpcd.tools.monitor import jitter  # noqa: E402


def test_daemon_jitter_with_a_monitor_attached_at_1khz(tmp_path: Path) -> None:
    quiet, watched = tmp_path / "quiet", tmp_path / "watched"
    quiet.mkdir()
    watched.mkdir()
    config = from_mapping({"controller": {"period_s": 0.001, "horizon": 400}}, "<timing>")
    with mt.monitor(None, "--runtime-dir", str(watched)) as url, \
            mt.consumer(url):
        result = jitter.measure(config, 0.001, 6.0, quiet, watched)
    print(result)
    bare, monitored = result["bare"], result["monitored"]
    feed = monitored["feed"]
    assert feed["attached_blocks"] == feed["blocks"] >= 3, result  # it was really attached
    assert feed["rows_sent"] >= 0.95 * monitored["cycles"], result  # the cycles measured
    assert bare["cycles"] > 1500 and monitored["cycles"] > 1000
    p99_bare = bare["wake_latency_us"]["p99"]
    assert monitored["wake_latency_us"]["p99"] <= 2 * p99_bare + 50, result
    assert monitored["late_share"] <= bare["late_share"] + 0.005, result
