"""The core commands of gpcd.cli: ``gain`` (JSON contract and table), ``simulate`` output modes,
the packaged default config, and ``python -m gpcd``; numbers against DESIGN.md's check value."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

Cli = Callable[[list[Any]], Any]
"""The ``cli`` fixture of conftest.py: runs gpcd in-process, returns (status, out, err)."""

PAPER_K = (-1.75067, -0.212547, -2.67989e-4, 0.253513)
PAPER_RADIUS = 0.940885


def test_gain_json_contract(cli: Cli) -> None:
    """``gpcd gain --json``: exactly DESIGN.md's keys; the paper's gain at T = 10 ms, N = 40."""
    r = cli(["gain", "--json"])
    assert r.status == 0 and r.err == ""
    g = json.loads(r.out)
    assert set(g) == {"K", "state", "period_s", "horizon", "lambda",
                      "closed_loop_spectral_radius"}
    assert g["state"] == ["theta1", "theta1_dot", "theta2_dot", "u_prev"]
    assert g["K"] == pytest.approx(PAPER_K, rel=5e-6)
    assert (g["period_s"], g["horizon"], g["lambda"]) == (0.01, 40, 40.0)
    assert isinstance(g["horizon"], int)
    assert g["closed_loop_spectral_radius"] == pytest.approx(PAPER_RADIUS, abs=2e-6)


def test_gain_json_follows_the_config(cli: Cli, write_config: Callable[..., Path]) -> None:
    """A longer period and horizon from --config reach the gain (0.4 s horizon either way)."""
    path = write_config("controller: {period_s: 0.005, horizon: 80, lambda: 10}\n")
    g = json.loads(cli(["gain", "--config", path, "--json"]).out)
    assert (g["period_s"], g["horizon"], g["lambda"]) == (0.005, 80, 10.0)
    assert g["K"] != pytest.approx(PAPER_K, rel=1e-2)
    assert g["closed_loop_spectral_radius"] < 1.0


def test_gain_table(cli: Cli) -> None:
    """The readable form names T, N, λ, each state with its K entry, and the radius."""
    r = cli(["gain"])
    assert r.status == 0
    assert "T = 0.01 s" in r.out and "N = 40" in r.out and "lambda = 40" in r.out
    entries = dict(re.findall(r"K\[(\w+)\s*\] = ([-+0-9.e]+)", r.out))
    assert list(entries) == ["theta1", "theta1_dot", "theta2_dot", "u_prev"]
    assert [float(v) for v in entries.values()] == pytest.approx(PAPER_K, rel=5e-6)
    radius = re.search(r"spectral radius ([0-9.]+)", r.out)
    assert radius is not None and float(radius.group(1)) == pytest.approx(PAPER_RADIUS, abs=2e-6)


def test_simulate_out_without_json_prints_the_summary(cli: Cli, tmp_path: Path) -> None:
    out = tmp_path / "deep" / "run.csv"
    out.parent.mkdir()  # a missing folder is refused (tests/test_simulate.py)
    r = cli(["simulate", "--duration", "2", "--out", out])
    assert r.status == 0
    assert r.out.startswith("stable after 200 cycles")
    lines = out.read_text("ascii").splitlines()
    assert len(lines) == 201 and lines[0].startswith("cycle,t,")


def test_simulate_duration_rounds_to_whole_periods(cli: Cli) -> None:
    assert json.loads(cli(["simulate", "--duration", "0.254", "--json"]).out)["steps"] == 25


def test_python_m_gpcd_runs_on_the_packaged_default(tmp_path: Path) -> None:
    """No --config, run from an unrelated directory: the embedded sim default is used."""
    proc = subprocess.run([sys.executable, "-m", "gpcd", "gain", "--json"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["K"] == pytest.approx(PAPER_K, rel=5e-6)
