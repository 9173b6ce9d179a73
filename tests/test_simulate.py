"""gpcd.tools.simulate and ``gpcd simulate``: the paper's §4 scenarios on the nonlinear plant, a
fall as a result, the JSON summary contract and the telemetry CSV — summaries re-derived here from
the telemetry, never compared with an earlier run's output."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gpcd.config import parse
from gpcd.configreader import ConfigError
from gpcd.tools.simulate import SimRun, run, settled_torque_nm

Cli = Callable[[list[Any]], Any]
"""The ``cli`` fixture of conftest.py: runs gpcd in-process, returns (status, out, err)."""

SUMMARY_KEYS = {"stable", "final_tilt_deg", "torque_ripple_nm", "settling_time_s",
                "peak_torque_nm", "peak_wheel_speed_rad_s", "steps", "fault"}
CSV_COLUMNS = ("cycle", "t", "theta1", "theta1_dot", "theta2_dot", "u", "voltage",
               "wake_latency_us", "work_us", "state", "theta1_true", "theta1_dot_true",
               "theta2_dot_true")


def simulate(duration_s: float, sim: str = "", other: str = "") -> SimRun:
    """Run with ``sim.sensors: ideal`` plus the given ``sim`` keys and other sections."""
    text = "sim:\n  sensors: ideal\n" + "".join(f"  {line}\n" for line in sim.splitlines())
    return run(parse(text + other, "<test>"), duration_s)


def settling_time(t: np.ndarray, theta1_rad: np.ndarray) -> float | None:
    """The first t after which |θ1| ≤ 0.5° holds to the end (None if the last sample is out)."""
    inside = np.abs(np.degrees(theta1_rad)) <= 0.5
    if not inside[-1]:
        return None
    out = np.nonzero(~inside)[0]
    return 0.0 if out.size == 0 else float(t[out[-1] + 1])


@pytest.fixture(scope="module")
def nominal() -> SimRun:
    return simulate(5.0)


def test_scenario_1_settles_within_about_a_second(nominal: SimRun) -> None:
    """Paper §4.1: from 18°, |θ1| ≤ 0.5° within about 1 s and thereafter; no fault."""
    c = nominal.columns
    assert c["theta1_true"][0] == pytest.approx(math.radians(18.0))
    settle = settling_time(c["t"], c["theta1_true"])
    assert settle is not None and settle <= 1.1
    assert np.max(np.abs(np.degrees(c["theta1_true"][c["t"] >= 1.1]))) <= 0.5
    s = nominal.summary
    assert s.stable and s.fault is None
    assert s.settling_time_s == pytest.approx(settle)
    assert s.steps == 500 == c["t"].size


def test_summary_is_derived_from_the_run(nominal: SimRun) -> None:
    """Peaks and the final tilt recomputed from the telemetry columns."""
    c, s = nominal.columns, nominal.summary
    assert s.final_tilt_deg == pytest.approx(math.degrees(c["theta1_true"][-1]), abs=1e-12)
    assert s.peak_torque_nm == pytest.approx(np.max(np.abs(c["u"])))
    assert 0.0 < s.peak_torque_nm <= 2.5
    assert s.peak_wheel_speed_rad_s == pytest.approx(np.max(np.abs(c["theta2_dot_true"])))
    assert s.peak_wheel_speed_rad_s > 10.0


def test_ideal_sensors_give_exact_angles_and_backward_differences(nominal: SimRun) -> None:
    """With ideal sensors θ1 is exact and θ̇1 the backward difference of the true angle."""
    c = nominal.columns
    np.testing.assert_array_equal(c["theta1"], c["theta1_true"])
    diff = np.diff(c["theta1_true"]) / 0.01
    np.testing.assert_allclose(c["theta1_dot"][1:], diff, rtol=1e-9, atol=1e-12)
    assert c["theta1_dot"][0] == 0.0


@pytest.mark.parametrize("inertia_error", [0.10, 0.45])
def test_scenario_2_inertia_error_is_stable(inertia_error: float) -> None:
    """Paper §4.2: ΔI of 10 % and 45 % in the plant only are stabilised."""
    r = simulate(6.0, f"inertia_error: {inertia_error}")
    assert r.summary.stable and r.summary.fault is None
    assert settling_time(r.columns["t"], r.columns["theta1_true"]) is not None


def test_scenario_2_45_percent_is_measurably_slower(nominal: SimRun) -> None:
    """ΔI = 45 % settles at least 1.5× later than nominal (the paper: 'slightly slower')."""
    slow = simulate(6.0, "inertia_error: 0.45")
    t_nominal = settling_time(nominal.columns["t"], nominal.columns["theta1_true"])
    t_slow = settling_time(slow.columns["t"], slow.columns["theta1_true"])
    assert t_nominal is not None and t_slow is not None
    assert t_slow > 1.5 * t_nominal


def test_a_fall_is_a_result_with_a_fault() -> None:
    """A torque limit of 2.5 mN m cannot hold 18°: the run ends at the tilt fault, with zero
    torque in that last cycle, and the summary says so."""
    r = simulate(5.0, other="motor: {voltage_limit: 0.01}\n")
    s, c = r.summary, r.columns
    assert not s.stable
    assert s.fault is not None and "max_tilt_deg" in s.fault
    assert s.settling_time_s is None
    assert s.steps == c["t"].size < 500
    assert math.degrees(abs(c["theta1"][-1])) > 35.0
    assert c["u"][-1] == 0.0
    assert s.peak_torque_nm == pytest.approx(0.0025)


def test_the_cli_json_summary_contract(cli: Cli,
                                       tmp_path: Path) -> None:
    """``gpcd simulate --json`` prints exactly DESIGN.md's keys with their types; exit 0."""
    r = cli(["simulate", "--duration", "2", "--json"])
    assert r.status == 0 and r.err == ""
    summary = json.loads(r.out)
    assert set(summary) == SUMMARY_KEYS
    assert summary["stable"] is True and summary["fault"] is None
    assert isinstance(summary["steps"], int) and summary["steps"] == 200
    for key in ("final_tilt_deg", "settling_time_s", "peak_torque_nm", "peak_wheel_speed_rad_s"):
        assert isinstance(summary[key], float)


def test_the_cli_reports_a_fall_with_exit_0(cli: Cli,
                                            write_config: Callable[..., Path]) -> None:
    path = write_config("motor: {voltage_limit: 0.01}\n")
    r = cli(["simulate", "--config", path, "--duration", "3", "--json"])
    assert r.status == 0
    summary = json.loads(r.out)
    assert summary["stable"] is False and summary["settling_time_s"] is None
    assert "max_tilt_deg" in summary["fault"]


def test_the_readable_summary(cli: Cli) -> None:
    r = cli(["simulate", "--duration", "3"])
    assert r.status == 0
    assert r.out.startswith("stable after 300 cycles")
    assert "settling (0.5°)" in r.out


def test_csv_rows_columns_and_time(cli: Cli,
                                   tmp_path: Path) -> None:
    """``--out``: DESIGN.md's columns, one row per cycle, ``cycle`` consecutive from 0, t = cycle·T,
    voltage = u / torque_per_volt, the state by name; and --json's steps equal the rows."""
    out = tmp_path / "run.csv"
    r = cli(["simulate", "--duration", "1.5", "--out", out, "--json"])
    assert r.status == 0
    with open(out, newline="", encoding="ascii") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames is not None
        assert set(CSV_COLUMNS) <= set(reader.fieldnames)
        assert reader.fieldnames[:2] == ["cycle", "t"]
        rows = list(reader)
    assert len(rows) == 150 == json.loads(r.out)["steps"]
    assert [int(row["cycle"]) for row in rows] == list(range(150))
    for row in rows:
        assert float(row["t"]) == pytest.approx(int(row["cycle"]) * 0.01, abs=1e-12)
        assert float(row["voltage"]) == pytest.approx(float(row["u"]) / 0.25, rel=1e-8,
                                                      abs=1e-12)
        assert row["state"] == "running"
    assert float(rows[0]["theta1_true"]) == pytest.approx(math.radians(18.0), rel=1e-8)


@pytest.mark.parametrize(("section", "kind"), [("motor", "none")])
def test_non_sim_drivers_are_refused(section: str, kind: str,
                                     cli: Cli,
                                     write_config: Callable[..., Path]) -> None:
    """A dry-run motor would leave the plant undriven: refused by dotted key, exit 2, one line."""
    path = write_config(f"drivers:\n  {section}: {{kind: {kind}}}\n")
    r = cli(["simulate", "--config", path, "--json"])
    assert r.status == 2 and r.out == ""
    assert r.err.count("\n") == 1
    assert str(path) in r.err and f"drivers.{section}.kind" in r.err and "sim" in r.err
    with pytest.raises(ConfigError):
        run(parse(f"drivers:\n  {section}: {{kind: {kind}}}\n", "<test>"), 1.0)


def test_unknown_driver_option_is_named_once(cli: Cli,
                                             write_config: Callable[..., Path]) -> None:
    """A sim driver's unknown option is refused when the drivers are built, the file named once."""
    path = write_config("drivers:\n  inclinometer: {kind: sim, port: /dev/ttyUSB0}\n")
    r = cli(["simulate", "--config", path])
    assert r.status == 2
    assert r.err.count("\n") == 1 and r.err.count(str(path)) == 1
    assert "drivers.inclinometer.port" in r.err and "unknown key" in r.err


def test_stable_means_the_whole_last_second() -> None:
    """1.5 s settles at about 1 s, but the last second [0.5, 1.5) holds larger tilts: not stable,
    although the final tilt is small and there is no fault."""
    r = simulate(1.5)
    c = r.columns
    last = c["t"] > c["t"][-1] - 1.0
    assert np.max(np.abs(np.degrees(c["theta1_true"][last]))) > 0.5
    assert abs(r.summary.final_tilt_deg) < 0.5 and r.summary.fault is None
    assert r.summary.stable is False


LQR = "controller: {kind: lqr, lambda: 40, terminal_weight: [1, 1, 1]}\n"


def test_a_limit_cycle_is_not_stable() -> None:
    """LQR at ΔI = −0.36 from 18° (closed-loop spectral radius 1.045 on that plant) stays within
    0.26° while its torque swings from rail to rail: no fault, tilt inside the band, not stable."""
    r = simulate(10.0, "inertia_error: -0.36", LQR)
    c, s = r.columns, r.summary
    last = c["t"] > c["t"][-1] - 1.0
    assert np.max(np.abs(np.degrees(c["theta1_true"][last]))) <= 0.5 and s.fault is None
    assert s.torque_ripple_nm == pytest.approx(np.ptp(c["u"][last]))
    assert s.torque_ripple_nm == pytest.approx(5.0)  # ±2.5 N m, the limit
    assert s.stable is False


def test_the_realistic_allowance_never_exceeds_half_a_rail_to_rail_swing() -> None:
    """With realistic sensors the rest-chatter allowance (0.35 N m) is absolute: at 0.15 N m it
    alone would accept more than the full swing (0.30 N m); capped at the limit, it cannot."""
    small = parse("motor: {torque_per_volt: 0.015, voltage_limit: 10}\n"
                  "sim: {sensors: realistic}\n", "<t>")
    assert settled_torque_nm(small) == pytest.approx(0.15)
    large = parse("sim: {sensors: realistic}\n", "<t>")
    limit = min(2.5, large.sim.sensor_model.drive.torque_limit_nm)
    assert settled_torque_nm(large) == pytest.approx(0.1 * limit + 0.35)


def test_a_slow_genuine_recovery_is_stable() -> None:
    """LQR at ΔI = −0.30 still converges at 10 s (ripple ~0.08 N m, 3 % of the limit): stable,
    as is GPC's recovery, whose torque is at rest (no ripple)."""
    r = simulate(10.0, "inertia_error: -0.30", LQR)
    assert 0.0 < r.summary.torque_ripple_nm < 0.1 * 2.5 and r.summary.stable
    nominal = simulate(5.0).summary
    assert nominal.stable and nominal.torque_ripple_nm < 1e-6


@pytest.mark.parametrize("config", ["sim.yaml", "paper-5.2-pushes.yaml",
                                    "bias-calibration.yaml"])
def test_realistic_sensors_at_rest_are_stable(config: str) -> None:
    """Quantised, noisy sensors make u chatter at rest (~0.1 N m peak-to-peak, ~13 % of the
    0.83 N m drive): a genuine rest is still stable; the chatter is within the allowance."""
    from gpcd.config import load
    from gpcd.tools.simulate import REST_CHATTER_NM

    base = load(Path(__file__).parent.parent / "config" / config)
    cfg = replace(base, sim=replace(base.sim, sensors="realistic",
                                    initial_tilt_deg=min(base.sim.initial_tilt_deg, 2.0)))
    s = run(cfg, base.sim.duration_s if config != "sim.yaml" else 5.0,
            keep_columns=False).summary
    assert 0.05 < s.torque_ripple_nm < REST_CHATTER_NM
    assert s.stable


@pytest.mark.parametrize("target", ["dir", "file-as-parent"])
def test_an_unwritable_out_is_refused_in_one_line(target: str, cli: Cli, tmp_path: Path) -> None:
    """``--out`` a directory, or below a regular file: exit 2, one line naming it, no traceback,
    and (opened before the run) no summary printed."""
    blocker = tmp_path / "plain"
    blocker.write_text("x")
    out = tmp_path if target == "dir" else blocker / "run.csv"
    r = cli(["simulate", "--duration", "1", "--out", out, "--json"])
    assert r.status == 2 and r.out == ""
    assert r.err.count("\n") == 1 and f"{out}: cannot write" in r.err


def test_real_drivers_are_refused_before_any_is_built(
        monkeypatch: pytest.MonkeyPatch, cli: Cli, write_config: Callable[..., Path]) -> None:
    """A rig config (every role a real kind — here a stand-in registered for the test, whose
    import would fail): refused by simulate at drivers.inclinometer.kind, nothing imported."""
    from drivers import registry

    for role in ("inclinometer", "encoder", "motor"):
        monkeypatch.setitem(registry.BUILTIN[role], "rigtest", "no_such_module:Driver")
    path = write_config("drivers:\n  inclinometer: {kind: rigtest}\n  encoder: {kind: rigtest}\n"
                        "  motor: {kind: rigtest}\n")
    r = cli(["simulate", "--config", path])
    assert r.status == 2 and r.err.count("\n") == 1
    assert f"{path}: drivers.inclinometer.kind: " in r.err and "'rigtest'" in r.err


def test_small_tilt_follows_the_linear_closed_loop() -> None:
    """From 0.2° the whole chain — sim drivers, ZOH, backward differences, law — must follow
    the linear closed loop computed here: eq (2) with θ2 as a fourth state, discretised by
    scipy, velocities as differences of the sampled angles (0 at the first sample)."""
    from scipy.signal import cont2discrete

    from gpcd.gpc import compute_gain
    from gpcd.model import PlantParams

    p, period = PlantParams(), 0.01
    w2 = p.ml * p.g / p.inertia
    a_c = np.array([[0, 1, 0, 0], [w2, 0, 0, 0], [0, 0, 0, 1], [-w2, 0, 0, 0]], dtype=float)
    b_c = np.array([[0], [-1 / p.inertia], [0], [(p.inertia + p.i2) / (p.inertia * p.i2)]])
    a_d, b_d, *_ = cont2discrete((a_c, b_c, np.eye(4), np.zeros((4, 1))), period, method="zoh")
    k = np.array(compute_gain(p, period, 40, 40.0).K)
    z = np.array([math.radians(0.2), 0.0, 0.0, 0.0])
    prev, u = z.copy(), 0.0
    theta1, torque = [], []
    for step in range(300):
        rates = (z[[0, 2]] - prev[[0, 2]]) / period if step else np.zeros(2)
        u = u - k @ np.array([z[0], rates[0], rates[1], u])
        theta1.append(z[0])
        torque.append(u)
        prev = z
        z = a_d @ z + b_d[:, 0] * u
    r = simulate(3.0, "initial_tilt_deg: 0.2")
    scale = math.radians(0.2)
    np.testing.assert_allclose(r.columns["theta1_true"], theta1, rtol=0, atol=2e-5 * scale)
    np.testing.assert_allclose(r.columns["u"], torque, rtol=0,
                               atol=2e-5 * float(np.max(np.abs(torque))))


@pytest.mark.parametrize("chunk", [1, 7, 100, 1000])
def test_the_online_summary_does_not_depend_on_the_chunk(chunk: int,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The summary is taken in a chunk of rows at a time; any chunk gives the figures of one
    chunk holding the whole run — settled, a last second that is not, a fall, a push at the end."""
    import gpcd.tools.simulate

    cases = [(5.0, "", ""), (1.5, "", ""), (3.0, "initial_tilt_deg: 30", ""),
             (2.0, "disturbances: [{kind: impulse, start_s: 1.98, duration_s: 0.02, "
                   "torque_nm: 3}]", "")]
    for duration, sim, other in cases:
        whole = simulate(duration, sim, other)
        monkeypatch.setattr(gpcd.tools.simulate, "CHUNK", chunk)
        chunked = simulate(duration, sim, other)
        monkeypatch.undo()
        assert chunked.summary == whole.summary, (duration, sim)
        for name, column in whole.columns.items():
            np.testing.assert_array_equal(chunked.columns[name], column)


def test_memory_does_not_grow_with_the_duration(tmp_path: Path) -> None:
    """``gpcd simulate`` keeps no row per cycle: 100 000 cycles peak at the memory of 1000
    (a ring of every cycle would add about 14 MB); --out is written as the run goes."""
    import subprocess
    import sys

    code = ("import resource, sys; from gpcd.cli import main; s = main(sys.argv[1:]); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(s)")
    config = tmp_path / "ideal.yaml"
    config.write_text("sim: {sensors: ideal}\n")
    peaks = []
    for duration in ("10", "1000"):
        out = tmp_path / f"run{duration}.csv"
        r = subprocess.run([sys.executable, "-c", code, "simulate", "--duration", duration,
                            "--config", str(config), "--out", str(out)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        peaks.append(int(r.stdout.split()[-1]))  # KiB
        assert sum(1 for _ in out.open()) == round(float(duration) / 0.01) + 1
    assert peaks[1] - peaks[0] < 4_000, peaks


def test_an_interrupted_run_keeps_its_rows(tmp_path: Path) -> None:
    """Ctrl-C in the middle of a run: the CSV holds every row of the chunks done."""
    out = tmp_path / "run.csv"
    seen: list[int] = []

    def interrupt(done: int, total: int) -> None:
        seen.append(done)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(parse("sim: {sensors: ideal}\n", "<test>"), 100.0, out, keep_columns=False,
            progress=interrupt)
    rows = out.read_text("ascii").splitlines()
    assert len(rows) == 1 + seen[-1] and seen[-1] < 10_000
    assert rows[-1].startswith(f"{seen[-1] - 1},")


def test_out_into_a_missing_folder_is_refused(cli: Cli, tmp_path: Path) -> None:
    """As ``gpcd plot``: a missing folder is a typo, not a folder to create."""
    out = tmp_path / "no" / "such" / "run.csv"
    r = cli(["simulate", "--duration", "1", "--out", out, "--json"])
    assert r.status == 2 and r.out == ""
    assert r.err.count("\n") == 1 and f"{out}: cannot write" in r.err
    assert "Traceback" not in r.err and "Error" not in r.err
    assert not (tmp_path / "no").exists()


def test_a_long_run_shows_its_progress_on_stderr_only(cli: Cli,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import gpcd.commands.simulate as command

    r = cli(["simulate", "--duration", "30", "--json"])
    assert r.status == 0 and r.err == ""  # a short run: no progress
    monkeypatch.setattr(command, "PROGRESS_AFTER_S", 0.0)
    monkeypatch.setattr(command, "PROGRESS_EVERY_S", (0.0, 0.0))
    r = cli(["simulate", "--duration", "30", "--json"])
    assert r.status == 0
    assert json.loads(r.out)["steps"] == 3000  # stdout: the JSON alone
    lines = r.err.splitlines()
    assert len(lines) == 3 and lines[0].startswith("gpcd simulate:  34.1 % (10 of 30 s")
    assert lines[-1].startswith("gpcd simulate: 100.0 % (30 of 30 s")
