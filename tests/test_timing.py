"""CI timing: the daemon's loop against a bare loop, measured interleaved in the same run.

Shared 2-core CI machines are noisy, so nothing here is a bare maximum: the full control loop
(the daemon's service on sim drivers at 1 kHz, horizon 400, with telemetry file and control
socket) must keep its wake-latency p99 within 2·p99_bare + 50 µs and its late-cycle share within
late_bare + 0.5 %, the bare loop measured in alternating blocks of the same run.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from gpcd.config import from_mapping
from gpcd.tools import bench


def test_daemon_jitter_against_a_bare_loop_at_1khz() -> None:
    config = from_mapping({"controller": {"period_s": 0.001, "horizon": 400}}, "<timing>")
    result = bench.run(config, 0.001, 4.0)
    bare, daemon = result["bare"], result["daemon"]
    assert bare["cycles"] > 1500 and daemon["cycles"] > 1500
    p99_bare = bare["wake_latency_us"]["p99"]
    p99_daemon = daemon["wake_latency_us"]["p99"]
    assert p99_daemon <= 2 * p99_bare + 50, result
    assert daemon["late_share"] <= bare["late_share"] + 0.005, result


def test_daemon_holds_1khz_with_every_cycle_in_telemetry(tmp_path: Path) -> None:
    cfg = tmp_path / "fast.yaml"
    cfg.write_text(yaml.safe_dump({
        "controller": {"period_s": 0.001, "horizon": 400},
        "sim": {"initial_tilt_deg": 5.0},
        "runtime": {"runtime_dir": str(tmp_path / "run"), "state_dir": str(tmp_path / "state"),
                    "telemetry": {"path": str(tmp_path / "t.csv")}},
    }))
    r = subprocess.run([sys.executable, "-m", "gpcd", "start", "--config", str(cfg),
                        "--duration", "3"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "t.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    assert [int(row[0]) for row in rows] == list(range(len(rows)))
    assert len(rows) > 2500
    theta = header.index("theta1_true")
    t = header.index("t")
    assert max(abs(float(row[theta])) for row in rows if float(row[t]) > 2.0) < 0.0087  # 0.5°
