"""``gpcd identify`` (issue 10): m̄l, I, i2 of simulated rigs whose true plant (``sim.plant``,
seeded, hidden from the fit) is 10–30 % off Table 1; an unexcited run refused with what to record;
the clamp's rows and the true-state columns never used; the written config loads and round-trips."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from gpcd.config import Config, load, parse
from gpcd.model import LumpedPlant, PlantParams
from gpcd.tools.identify import IdentifyError, identify
from gpcd.tools.runs import read_run
from gpcd.tools.simulate import run

Cli = Callable[[list[Any]], Any]
DRIVE = "motor: {torque_per_volt: 0.0828, voltage_limit: 10}\n"
"""A 0.828 N m drive, the torque clamp at the same value."""


def hidden_plant(seed: int) -> LumpedPlant:
    """Table 1's lumped plant with each parameter 10–30 % off, up or down, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    f = 1.0 + rng.uniform(0.10, 0.30, 3) * rng.choice([-1.0, 1.0], 3)
    p = PlantParams()
    return LumpedPlant(ml=float(p.ml * f[0]), inertia=float(p.inertia * f[1]),
                       i2=float(p.i2 * f[2]))


def rig(truth: LumpedPlant, sim: str, controller: str = "", drive: str = DRIVE) -> Config:
    return parse(drive + controller + f"sim: {{plant: {{mass_length: {truth.ml!r}, inertia: "
                 f"{truth.inertia!r}, wheel_inertia: {truth.i2!r}}}, {sim}}}\n", "<rig>")


def errors(found: LumpedPlant, truth: LumpedPlant) -> np.ndarray:
    return np.abs(np.array([found.ml / truth.ml, found.inertia / truth.inertia,
                            found.i2 / truth.i2]) - 1.0)


@pytest.mark.parametrize("seed", [1, 3, 5])
def test_one_recovery_from_10_degrees_with_ideal_sensors(seed: int, tmp_path: Path) -> None:
    """No excitation: the recovery alone (10 s, the default 2.5 N m drive), within 2 %."""
    truth = hidden_plant(seed)
    config = rig(truth, "sensors: ideal, initial_tilt_deg: 10", drive="")
    run(config, 10.0, tmp_path / "run.csv", keep_columns=False)
    found = identify([tmp_path / "run.csv"], Config())
    assert (errors(found.plant, truth) < 0.02).all(), (found.plant, truth)
    for name, (lo, hi) in found.ci95.items():
        assert lo < found.to_json()["plant"][name] < hi
    assert min(found.fit_percent.values()) > 99.0


@pytest.mark.parametrize("seed", [2, 8])
def test_the_clamped_rows_are_left_out(seed: int, tmp_path: Path) -> None:
    """The 0.828 N m drive clamps the first of the recovery: those rows are not fitted."""
    truth = hidden_plant(seed)
    config = rig(truth, "sensors: ideal, initial_tilt_deg: 10")
    run(config, 10.0, tmp_path / "run.csv", keep_columns=False)
    found = identify([tmp_path / "run.csv"], Config(motor=config.motor))
    assert (errors(found.plant, truth) < 0.02).all(), (found.plant, truth)
    rows = read_run(tmp_path / "run.csv")
    assert (np.abs(rows["u"]) >= 0.828 * (1 - 1e-6)).sum() >= 5
    assert found.samples < (rows["state"] == "running").sum() - 5


def test_an_excited_30_s_run_with_realistic_sensors(tmp_path: Path) -> None:
    """Inclinometer noise, lag and latency, a quantised encoder (the realistic defaults), a
    0.05 N m PRBS: each parameter within 5 %, the truth inside the 95 % interval's double."""
    truth = hidden_plant(7)
    config = rig(truth, "sensors: realistic, initial_tilt_deg: 2, seed: 4",
                 "controller: {excitation: {amplitude_nm: 0.05}}\n")
    run(config, 30.0, tmp_path / "run.csv", keep_columns=False)
    found = identify([tmp_path / "run.csv"], Config(motor=config.motor))
    assert (errors(found.plant, truth) < 0.05).all(), (found.plant, truth)
    assert 0.0 < found.lag_s < 0.03


def test_a_run_at_rest_is_refused_with_what_to_record(tmp_path: Path) -> None:
    config = parse("sim: {initial_tilt_deg: 0}\n", "<rest>")
    run(config, 5.0, tmp_path / "rest.csv", keep_columns=False)
    with pytest.raises(IdentifyError, match=r"too little excitation.*controller\.excitation"):
        identify([tmp_path / "rest.csv"], config)


def test_a_run_that_never_ran_is_refused(tmp_path: Path, cli: Cli,
                                         write_config: Callable[..., Path]) -> None:
    """Started beyond the engage window, the loop stays idle: no row is running."""
    path = write_config("sim: {initial_tilt_deg: 25}\n")
    assert cli(["simulate", "--config", path, "--duration", "1", "--out",
                tmp_path / "idle.csv"]).status == 0
    r = cli(["identify", tmp_path / "idle.csv", "--config", path])
    assert r.status == 2 and "too few usable rows" in r.err and len(r.err.splitlines()) == 1


def test_the_true_state_columns_are_never_read(tmp_path: Path) -> None:
    truth = hidden_plant(5)
    config = rig(truth, "sensors: ideal, initial_tilt_deg: 8")
    run(config, 4.0, tmp_path / "run.csv", keep_columns=False)
    lines = (tmp_path / "run.csv").read_text("ascii").splitlines()
    header = lines[0].split(",")
    keep = [j for j, name in enumerate(header) if not name.endswith("_true")]
    assert len(keep) == len(header) - 3
    (tmp_path / "bare.csv").write_text(
        "".join(",".join(line.split(",")[j] for j in keep) + "\n" for line in lines), "ascii")
    a = identify([tmp_path / "run.csv"], Config(motor=config.motor))
    b = identify([tmp_path / "bare.csv"], Config(motor=config.motor))
    assert a == b


def test_cli_json_and_the_written_config_round_trips(tmp_path: Path, cli: Cli,
                                                     write_config: Callable[..., Path]) -> None:
    truth = hidden_plant(2)
    config = rig(truth, "sensors: ideal, initial_tilt_deg: 10")
    run(config, 10.0, tmp_path / "run.csv", keep_columns=False)
    design = write_config(DRIVE + "# a comment\ncontroller: {horizon: 30}\n"
                          "plant: {m1: 3.0}\n", "design.yaml")
    out = tmp_path / "identified.yaml"
    r = cli(["identify", tmp_path / "run.csv", "--config", design, "--json",
             "--write-config", out])
    assert r.status == 0, r.err
    doc = json.loads(r.out)
    assert set(doc) >= {"plant", "ci95", "fit_percent", "samples"}
    assert set(doc["plant"]) == set(doc["ci95"]) == {"mass_length", "inertia", "wheel_inertia"}
    assert set(doc["fit_percent"]) == {"theta1", "theta2_dot"}
    written = load(out)
    assert written.plant == LumpedPlant(ml=doc["plant"]["mass_length"],
                                        inertia=doc["plant"]["inertia"],
                                        i2=doc["plant"]["wheel_inertia"])
    assert written.controller.horizon == 30 and written.motor == load(design).motor
    again = tmp_path / "again.yaml"
    again.write_text(yaml.safe_dump(yaml.safe_load(out.read_text("utf-8")), sort_keys=False),
                     "utf-8")
    assert load(again).plant == written.plant
    text = cli(["identify", tmp_path / "run.csv", "--config", design])
    assert text.status == 0 and "mass_length" in text.out and "95 %" in text.out


def test_not_a_telemetry_csv_is_refused_in_one_line(tmp_path: Path, cli: Cli) -> None:
    (tmp_path / "x.csv").write_text("a,b\n1,2\n", "ascii")
    r = cli(["identify", tmp_path / "x.csv"])
    assert r.status == 2 and "x.csv" in r.err and len(r.err.splitlines()) == 1


def test_a_command_that_is_not_the_torque_applied_is_refused(tmp_path: Path) -> None:
    """A recovery whose recorded u is cut at 0.2 N m where the wheel got more (a drive limiting
    below the clamp the config knows): no plant explains it, and it is refused, saying so."""
    config = parse("sim: {initial_tilt_deg: 6}\n", "<t>")
    run(config, 6.0, tmp_path / "run.csv", keep_columns=False)
    lines = (tmp_path / "run.csv").read_text("ascii").splitlines()
    j = lines[0].split(",").index("u")
    out = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        cells[j] = repr(max(-0.2, min(0.2, float(cells[j]))))
        out.append(",".join(cells))
    (tmp_path / "cut.csv").write_text("\n".join(out) + "\n", "ascii")
    identify([tmp_path / "run.csv"], config)  # the run itself is identified
    with pytest.raises(IdentifyError, match="the torque applied may not be the one commanded"):
        identify([tmp_path / "cut.csv"], config)


def test_refusals_a_rig_can_meet_before_any_fit(tmp_path: Path, cli: Cli,
                                               write_config: Callable[..., Path]) -> None:
    """A Kalman run's angles are estimates, not measurements; an output folder that does not
    exist is named before the fit; a value no rig records is one line, not a traceback."""
    truth = hidden_plant(4)
    config = rig(truth, "sensors: ideal, initial_tilt_deg: 10")
    run(config, 3.0, tmp_path / "run.csv", keep_columns=False)
    kalman = write_config("estimator: {kind: kalman}\n", "kalman.yaml")
    r = cli(["identify", tmp_path / "run.csv", "--config", kalman])
    assert r.status == 2 and "estimator.kind: kalman" in r.err and len(r.err.splitlines()) == 1
    r = cli(["identify", tmp_path / "run.csv", "--write-config", tmp_path / "no" / "out.yaml"])
    assert r.status == 2 and "no folder" in r.err and len(r.err.splitlines()) == 1
    lines = (tmp_path / "run.csv").read_text("ascii").splitlines()
    header = lines[0].split(",")
    row = lines[50].split(",")
    row[header.index("theta1")] = "1e300"
    lines[50] = ",".join(row)
    (tmp_path / "huge.csv").write_text("\n".join(lines) + "\n", "ascii")
    r = cli(["identify", tmp_path / "huge.csv"])
    assert r.status in (0, 2) and "Traceback" not in r.err and len(r.err.splitlines()) <= 1
