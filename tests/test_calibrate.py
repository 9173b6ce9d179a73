"""gpcd.tools.calibrate: a known inclinometer bias in sim is recovered from the wheel's drift."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gpcd.cli import main
from gpcd.config import parse
from gpcd.gain import gain_for
from gpcd.model import PlantParams, discrete_model
from gpcd.tools import simulate
from gpcd.tools.calibrate import (
    CalibrationError,
    drift_per_degree,
    estimate_bias,
    read_telemetry,
    steady_rows,
)

BIASED = """
estimator: {kind: %s}
sim:
  initial_tilt_deg: 0
  sensors: realistic
  seed: 8
  sensor_model: {inclinometer: {bias_deg: %s}}
"""


def test_the_drift_per_degree_is_114_rad_s_at_the_papers_gain() -> None:
    assert drift_per_degree(gain_for(parse("{}", "t"))) == pytest.approx(-114.0, abs=0.05)


def test_the_drift_is_the_steady_state_of_the_linear_closed_loop() -> None:
    # Independently: the extended closed loop x⁺ = A x + B Δu, Δu = −K (x + [b, 0, 0, 0]) has
    # the fixed point x* = (I − A + B K)⁻¹ (−B K0 b); its θ̇2 entry per degree of b.
    from gpcd.gpc import extended_model

    gain = gain_for(parse("{}", "t"))
    a, b, _ = extended_model(*discrete_model(PlantParams(), 0.01))
    k = np.array([gain.K])
    bias = math.radians(1.0)
    fixed = np.linalg.solve(np.eye(4) - a + b @ k, -b[:, 0] * gain.K[0] * bias)
    assert fixed[2] == pytest.approx(drift_per_degree(gain), rel=1e-9)
    assert fixed[0] == pytest.approx(0.0, abs=1e-12)  # truly upright
    assert fixed[3] == pytest.approx(0.0, abs=1e-12)  # at zero torque


@pytest.mark.parametrize("kind, bias_deg", [("difference", 0.8), ("difference", -1.5),
                                            ("filtered", 0.3)])
def test_a_known_bias_is_recovered_within_0_05_deg(kind: str, bias_deg: float,
                                                   tmp_path: Path) -> None:
    config = parse(BIASED % (kind, bias_deg), "t")
    out = tmp_path / "run.csv"
    run = simulate.run(config, 20.0, out)
    assert run.summary.fault is None
    # Through the telemetry CSV, as on a rig.
    c = read_telemetry(out)
    mask = steady_rows(c, 5.0)
    cal = estimate_bias(gain_for(config), config.plant, c["t"][mask], c["theta2"][mask],
                        c["u"][mask])
    assert cal.bias_deg == pytest.approx(bias_deg, abs=0.05)
    assert cal.offset_deg == pytest.approx(bias_deg, abs=0.05)
    assert cal.wheel_speed_rad_s == pytest.approx(-114.0 * bias_deg, rel=0.02)


def test_the_offset_is_proposed_in_the_drivers_convention() -> None:
    # θ1 = sign × (reading − offset_deg): a bias b read through sign −1 moves the offset by −b.
    gain = gain_for(parse("{}", "t"))
    t = np.linspace(0.0, 10.0, 1001)
    omega = drift_per_degree(gain) * 0.4
    cal = estimate_bias(gain, PlantParams(), t, omega * t, np.zeros_like(t),
                        current_offset_deg=2.0, sign=-1)
    assert cal.bias_deg == pytest.approx(0.4, rel=1e-9)
    assert cal.offset_deg == pytest.approx(1.6, rel=1e-9)


def test_calibrate_command_on_a_simulated_kalman_loop(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "k.yaml"
    cfg.write_text(BIASED % ("kalman", 0.6))
    assert main(["calibrate", "--config", str(cfg), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["bias_deg"] == pytest.approx(0.6, abs=0.05)
    # The Kalman loop drifts faster than the law's −K0/K2 alone would say.
    assert abs(result["drift_rad_s_per_deg"]) > 120.0


def test_calibrate_refuses_a_run_that_never_ran(tmp_path: Path) -> None:
    csv = tmp_path / "r.csv"
    csv.write_text("cycle,t,theta2,u,state\n0,0,0,0,idle\n1,0.01,0,0,idle\n")
    with pytest.raises(CalibrationError):
        steady_rows(read_telemetry(csv), 0.0)
    assert main(["calibrate", str(csv)]) == 2


def test_the_kalman_loop_ratio_of_a_rig_config_runs_on_sim_drivers() -> None:
    """A rig config (serial, counter, DAC kinds) with a Kalman estimator: the loop's drift ratio
    is still found, by simulating the same loop on the sim drivers."""
    from dataclasses import replace

    from gpcd.config import load
    from gpcd.tools.calibrate import simulated_drift_per_degree

    rig = load(Path(__file__).resolve().parent.parent / "config" / "rig.yaml")
    rig = replace(rig, estimator=replace(rig.estimator, kind="kalman"))
    ratio = simulated_drift_per_degree(rig, duration_s=10.0)
    assert -200.0 < ratio < -50.0  # rad/s per degree: the order of −K0/K2 (−114 for differences)


@pytest.mark.parametrize(("content", "words"), [
    (None, "no such file"),
    ("dir", "cannot read: Is a directory"),
    (b"\xff\xfe\n", "not a gpcd telemetry CSV (not ASCII text)"),
    (b"a,b\n1,2\n", "no column 'state' in the header"),
    (b"t,theta2,u,state\n0,x,0,running\n", "line 2, column 'theta2': 'x' is not a number"),
])
def test_a_bad_run_is_one_line_without_class_names(content: bytes | str | None, words: str,
                                                   tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.csv"
    if content == "dir":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    assert main(["calibrate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and str(path) in err, err
    assert err.count(str(path)) == 1
    assert "Error" not in err and "Traceback" not in err


def test_a_simulated_run_longer_than_an_hour_is_refused(capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    """Its every row is kept: --duration 1e9 would fill the memory before it starts."""
    assert main(["calibrate", "--duration", "1e9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "at most 3600 s" in err
