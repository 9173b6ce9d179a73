"""``gpcd bench``'s verdict (holds the rate or not, exit 1 past the stated bounds) and its
progress on stderr, stdout staying the JSON report. The timing itself is tests/test_timing.py's."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from gpcd.cli import main
from gpcd.tools import bench


def report(late_share: float, overruns: int) -> dict[str, Any]:
    """A :func:`gpcd.tools.bench.run` report with the daemon loop's late share and overruns."""
    part = {"cycles": 1000, "wake_latency_us": {"p50": 1.0, "p99": 5.0, "max": 9.0},
            "late_share": late_share}
    return {"period_s": 0.01, "horizon": 40, "duration_s": 1.0, "late_threshold_us": 1000.0,
            "bare": dict(part, late_share=0.0),
            "daemon": {**part, "work_us": {"p50": 9.0, "p99": 20.0, "max": 30.0},
                       "overruns": overruns},
            "step_us": {"p50": 1.0, "p99": 2.0},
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
