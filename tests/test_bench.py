"""``gpcd bench``'s verdict (holds the rate or not, exit 1 past the stated bounds) and its
progress on stderr, stdout staying the JSON report. The timing itself is tests/test_timing.py's."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest

from drivers.base import Sample
from gpcd.cli import main
from gpcd.config import parse
from gpcd.tools import bench, simulate


def report(late_share: float, overruns: int) -> dict[str, Any]:
    """A :func:`gpcd.tools.bench.run` report with the daemon loop's late share and overruns."""
    part = {"cycles": 1000, "wake_latency_us": {"p50": 1.0, "p99": 5.0, "max": 9.0},
            "late_share": late_share}
    return {"period_s": 0.01, "horizon": 40, "duration_s": 1.0, "late_threshold_us": 1000.0,
            "bare": dict(part, late_share=0.0),
            "daemon": {**part, "work_us": {"p50": 9.0, "p99": 20.0, "max": 30.0},
                       "overruns": overruns},
            "step_us": {"p50": 1.0, "p99": 2.0, "replayed_cycles": 1000},
            "sim": {"initial_tilt_deg": 18.0, "disturbances": 0, "duration_s": 10.0,
                    "restarts": 0, "faults": []},
            "realtime": {"applied": [], "warnings": []}}


def test_the_verdict_and_its_bounds() -> None:
    assert bench.verdict(report(0.0, 0))["holds_rate"] is True
    assert bench.verdict(report(bench.MAX_LATE_SHARE, 0))["holds_rate"] is True  # at the bound
    late = bench.verdict(report(0.02, 0))
    assert late["holds_rate"] is False and late["reasons"] == [
        "2.00 % of cycles late (> 1000 us), above 1 %"]
    over = bench.verdict(report(0.0, 3))
    assert over["holds_rate"] is False and over["reasons"] == ["3 overruns, above 0"]
    assert bench.verdict(report(0.02, 3), max_late_share=0.05, max_overruns=3)["holds_rate"]


@pytest.mark.parametrize(("late", "overruns", "status"), [(0.0, 0, 0), (0.3, 0, 1), (0.0, 2, 1)])
def test_the_command_exits_1_when_the_rate_is_not_held(
        late: float, overruns: int, status: int, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(bench, "run", lambda *a, **k: report(late, overruns))
    assert main(["bench", "--duration", "1", "--json"]) == status
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # stdout: the JSON report alone
    assert result["verdict"]["holds_rate"] is (status == 0)
    assert ("the rate is not held" in captured.err) is (status == 1)
    assert main(["bench", "--duration", "1"]) == status
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("verdict: holds the 0.01 s rate" if status == 0 else
                              "verdict: does NOT hold the 0.01 s rate: ")


def test_the_bounds_are_options(monkeypatch: pytest.MonkeyPatch,
                                capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(bench, "run", lambda *a, **k: report(0.3, 2))
    assert main(["bench", "--max-late-share", "0.5", "--max-overruns", "2"]) == 0
    capsys.readouterr()
    for bad in (["--max-late-share", "2"], ["--max-late-share", "x"], ["--max-overruns", "-1"]):
        assert main(["bench", *bad]) == 2
        assert capsys.readouterr().err.count("\n") == 1


def test_a_real_bench_reports_progress_on_stderr_and_json_on_stdout() -> None:
    r = subprocess.run([sys.executable, "-m", "gpcd", "bench", "--duration", "1", "--json",
                        "--max-late-share", "1", "--max-overruns", "1000000"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result["verdict"] == {"holds_rate": True, "max_late_share": 1.0,
                                 "max_overruns": 1000000, "reasons": []}
    progress = r.stderr.splitlines()
    assert progress[-1] == "gpcd bench: 1.0 of 1 s" and len(progress) == 4, r.stderr


@pytest.mark.parametrize("args", [["--period", "1e-9"], ["--period", "100"],
                                  ["--duration", "1e9"]])
def test_a_period_or_duration_out_of_bounds_is_refused(args: list[str],
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """1e-9 s stretched the horizon to 4e8 and hung; 100 s waited a cycle per block; 1e9 s
    kept every latency. Refused in one line, naming the bound."""
    assert main(["bench", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("[0.0001, 0.05] s" in err or "at most 3600 s" in err)


def test_bench_keeps_the_sim_start_and_disturbances() -> None:
    """The timed run is the config's simulation, not the upright rest."""
    config = parse("sim: {initial_tilt_deg: 12, disturbances: [{kind: impulse, start_s: 0.1, "
                   "duration_s: 0.1, torque_nm: 0.5}]}\n", "t")
    cfg = bench.bench_config(config, 0.001)
    assert cfg.sim.initial_tilt_deg == 12.0 and cfg.sim.disturbances == config.sim.disturbances
    assert cfg.controller.horizon == 400  # N·T kept at 1 kHz


def test_the_step_is_timed_on_the_recovery() -> None:
    """The step's replayed inputs are the closed loop's from the sim start: from 18° the first
    sample reads 18°, and replayed into a fresh step they give gpcd simulate's commands."""
    config = parse("sim: {initial_tilt_deg: 18, duration_s: 2}\n", "t")
    inputs = bench.record_inputs(config, 20_000)
    assert len(inputs) == 200  # sim.duration_s at T = 10 ms
    assert inputs.has_body[0] and math.degrees(inputs.body_value[0]) == pytest.approx(18.0)
    from gpcd.controller import make_step
    from gpcd.gain import gain_for
    from gpcd.safety import Supervisor

    step = make_step(config, gain_for(config), Supervisor(armed=True))
    step.reset(inputs.now_ns[0])
    u = []
    for i in range(len(inputs)):
        body, wheel = Sample(), Sample()
        body.value, body.stamp_ns = inputs.body_value[i], inputs.body_stamp_ns[i]
        wheel.value, wheel.stamp_ns = inputs.wheel_value[i], inputs.wheel_stamp_ns[i]
        u.append(step.step(body if inputs.has_body[i] else None,
                           wheel if inputs.has_wheel[i] else None, inputs.now_ns[i]))
    np.testing.assert_array_equal(u, simulate.run(config, 2.0).columns["u"])
    assert max(abs(v) for v in u) > 1.9  # the recovery's peak, not the rest's
    assert bench.time_step(config, calls=500)["replayed_cycles"] == 200


def test_the_full_blocks_are_one_run_restarted_at_its_end() -> None:
    """Plant time stops between the full blocks; the run restarts from the sim start once
    sim.duration_s has run (0.2 s here: 2 blocks of 0.25 s, one restart) or at a fault."""
    config = parse("sim: {initial_tilt_deg: 5, duration_s: 0.2}\n", "t")
    r = bench.run(config, 0.01, 1.0)
    assert r["sim"] == {"initial_tilt_deg": 5.0, "disturbances": 0, "duration_s": 0.2,
                        "restarts": 1, "faults": []}
    assert r["daemon"]["cycles"] >= 45
    fall = bench.run(parse("sim: {initial_tilt_deg: 19}\nmotor: {voltage_limit: 2}\n", "t"),
                     0.01, 1.5)
    # Built while plant time stands still, each run engages at 19° (inside the 20° window)
    # and falls past 35° in about 0.21 s: a tilt fault in each of the three full blocks.
    assert fall["sim"]["restarts"] == 2 and len(fall["sim"]["faults"]) == 3
    assert all(f.startswith("tilt") for f in fall["sim"]["faults"])


def test_the_paused_clock_stands_still_while_paused() -> None:
    """It starts paused; resumed it runs with the monotonic clock, less every pause."""
    clock = bench.PausedClock()
    t0 = clock()
    time.sleep(0.02)
    assert clock() == t0
    clock.resume()
    time.sleep(0.02)
    t1 = clock()
    assert 15_000_000 <= t1 - t0 < 1_000_000_000
    clock.pause()
    time.sleep(0.02)
    assert clock() - t1 < 5_000_000
    clock.resume()
    assert clock() - t1 < 5_000_000


def test_cgpc_is_timed_with_its_bound_active_and_recovers() -> None:
    """cgpc from 16.5° at 1 N m (its edge is 17.06°, gpc's 15.22°): the timed cycles run the
    QP, and the body, held until the loop's first command, is recovered in every run."""
    # the real-time limit at 0.9 of the period: the cold solve (~0.9 ms, 98 iterations) must not
    # be cut on a loaded machine, where it has taken 6.8 ms
    config = parse("controller: {kind: cgpc, horizon: 100, constraints: {max_solve_share: 0.9}}\n"
                   "motor: {voltage_limit: 4}\n"
                   "sim: {initial_tilt_deg: 16.5, duration_s: 0.4}\n", "t")
    r = bench.run(config, 0.01, 1.0)
    assert r["sim"]["faults"] == []  # a fall from there faults within 0.3 s
    assert r["sim"]["qp_solves"] >= 10 and r["sim"]["qp_fallbacks"] == 0
    assert "qp_solves" not in bench.run(parse("sim: {duration_s: 0.4}\n", "t"), 0.01, 0.5)["sim"]
