"""Paper §5.2's scenario configs hold with realistic sensors and drive; the persistent load's
steady state is the one eq (1) and the gain predict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gpcd.cli import main
from gpcd.config import load
from gpcd.gain import gain_for
from gpcd.tools import simulate

CONFIG = Path(__file__).resolve().parent.parent / "config"


@pytest.mark.parametrize("name, duration_s", [
    ("paper-5.2-pushes", 30.0), ("paper-5.2-mass", 20.0), ("paper-5.2", 30.0)])
def test_the_scenarios_stay_up_with_realistic_sensors_and_drive(name: str,
                                                                duration_s: float) -> None:
    config = load(CONFIG / f"{name}.yaml")
    assert config.sim.sensors == "realistic"
    assert config.motor.torque_limit_nm <= config.sim.sensor_model.drive.torque_limit_nm + 1e-12
    run = simulate.run(config, duration_s)
    assert run.summary.fault is None
    assert run.summary.steps == round(duration_s / config.controller.period_s)
    pushes = [d.start_s for d in config.sim.disturbances if d.kind == "impulse"]
    if pushes:
        assert pushes == [8.0, 12.0, 17.0, 26.0]
        c = run.columns
        # Each push is felt (the body is knocked well past the noise) and recovered from.
        for t0 in pushes:
            window = (c["t"] >= t0) & (c["t"] < t0 + 1.0)
            assert np.max(np.abs(np.degrees(c["theta1_true"][window]))) > 1.0
        assert abs(run.summary.final_tilt_deg) < 3.0


def test_the_pushes_scenario_through_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["simulate", "--config", str(CONFIG / "paper-5.2-pushes.yaml"),
                   "--duration", "30", "--json"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["fault"] is None and summary["stable"] is True


def test_under_a_persistent_load_the_body_leans_and_the_wheel_turns_steadily() -> None:
    config = load(CONFIG / "paper-5.2-mass.yaml")
    (mass,) = config.sim.disturbances
    c = simulate.run(config, 20.0).columns
    late = c["t"] >= 15.0
    # Steady state of eq (1) at constant wheel speed: C2 = 0, so gravity alone balances the
    # mass: (m̄l + m d cos φ) g sin θ1 + m d sin φ g cos θ1 = 0.
    phi = math.radians(mass.angle_deg)
    ml = config.plant.ml + mass.mass_kg * mass.distance_m * math.cos(phi)
    lean = -math.atan2(mass.mass_kg * mass.distance_m * math.sin(phi), ml)
    assert np.mean(c["theta1_true"][late]) == pytest.approx(lean, abs=math.radians(0.05))
    # And Δu = 0 with u = 0 leaves K0 θ1 + K2 θ̇2 = 0: the wheel speed the lean commands.
    k = gain_for(config).K
    assert np.mean(c["theta2_dot_true"][late]) == pytest.approx(-k[0] / k[2] * lean, rel=0.03)
    assert abs(np.mean(c["u"][late])) < 0.01



def test_the_section_5_2_pushes_run_whole_without_duration(capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    """`gpcd simulate --config config/paper-5.2-pushes.yaml`, no --duration, covers the last
    push (26 s) and holds: the config's sim.duration_s is 30 s."""
    assert main(["simulate", "--config", str(CONFIG / "paper-5.2-pushes.yaml"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 3000 and summary["fault"] is None
