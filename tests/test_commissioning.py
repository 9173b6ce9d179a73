"""Commissioning: ``gpcd jog`` names the sign to flip, ``gpcd probe`` reads without driving, and
``config/rig.yaml`` loads. Jog runs against the emulator in process (every wiring error) and as
two processes (``gpcd emulate`` + ``gpcd jog``)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest
from drivertools import GPCD, close_rig, emulated_rig, wait_for_frames

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.cli import main as gpcd_main
from gpcd.config import Config, load
from gpcd.runtime.clock import VirtualClock
from gpcd.tools.jog import Recording, assess, run_jog
from sim.emulator import Emulator, EmulatorOptions

ROOT = Path(__file__).resolve().parent.parent


def jog_in_process(tmp_path: Path, motor_sign: int, encoder_sign: int,
                   stiffness: float = 20.0) -> tuple[Recording, Emulator]:
    return jog_on_emulator(tmp_path, EmulatorOptions(
        hold_deg=0.0, motor_sign=motor_sign, encoder_sign=encoder_sign,
        hold_stiffness_nm_per_rad=stiffness))


def jog_on_emulator(tmp_path: Path, options: EmulatorOptions) -> tuple[Recording, Emulator]:
    """The jog's loop in lockstep with the emulator on a virtual clock: its wait ticks the
    emulator every 1 ms up to the deadline."""
    clock = VirtualClock(10**9)
    emulator, _, drivers = emulated_rig(tmp_path / "rig", options, clock)
    wait = emulator.lockstep(0.001, then=lambda: wait_for_frames(drivers))
    try:
        rec = run_jog(drivers, clock, wait,
                      torque_nm=0.05, pulse_s=0.2, period_s=0.01, max_wheel_speed_rad_s=1500)
    finally:
        close_rig(emulator, drivers)
    return rec, emulator


@pytest.mark.parametrize("motor_sign,encoder_sign,motor,encoder", [
    (1, 1, "ok", "ok"), (-1, 1, "flip", "ok"), (1, -1, "ok", "flip"), (-1, -1, "flip", "flip"),
])
def test_jog_names_the_sign_to_flip(tmp_path: Path, motor_sign: int, encoder_sign: int,
                                    motor: str, encoder: str) -> None:
    rec, emulator = jog_in_process(tmp_path, motor_sign, encoder_sign)
    assert rec.fault is None
    verdict = assess(rec, Config().plant.i2)
    assert (verdict.motor_sign, verdict.encoder_sign) == (motor, encoder), verdict.advice
    assert verdict.accel_ratio == pytest.approx(motor_sign * encoder_sign, rel=0.1)
    assert verdict.ok == (motor == encoder == "ok")
    # The braking pulse brought the wheel back to rest, and the DAC was left at zero.
    assert abs(emulator.body.plant.theta2_dot) < 2.0
    assert emulator.rig is not None and emulator.rig.last_raw == emulator.rig.zero_raw


def test_jog_with_a_rigid_hold_cannot_tell_which_sign(tmp_path: Path) -> None:
    rec, _ = jog_in_process(tmp_path, -1, 1, stiffness=2000.0)  # the body hardly budges
    verdict = assess(rec, Config().plant.i2)
    assert verdict.motor_sign == verdict.encoder_sign == "unknown"
    assert any("flip one of motor.sign and encoder.sign" in a for a in verdict.advice)


def test_jog_when_the_wheel_does_not_move() -> None:
    rec = Recording(0.05, 0.2)
    for k in range(90):
        rec.body_t.append(k * 0.01)
        rec.body.append(0.0)
        rec.wheel_t.append(k * 0.01)
        rec.wheel.append(1.0)
    verdict = assess(rec, 0.0004176)
    assert verdict.encoder_sign == verdict.motor_sign == "unknown"
    assert "hardly moved" in verdict.advice[0]


@pytest.fixture
def emulate(tmp_path: Path) -> Iterator[object]:
    procs: list[subprocess.Popen[str]] = []

    def start(*extra: str) -> Path:
        config = tmp_path / f"rig{len(procs)}.yaml"
        proc = subprocess.Popen([*GPCD, "emulate", "--write-config", str(config), *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        deadline = time.monotonic() + 20
        while not config.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "gpcd emulate never wrote its config"
            time.sleep(0.02)
        return config

    yield start
    for proc in procs:
        proc.terminate()
        proc.wait(timeout=10)


def test_jog_against_gpcd_emulate_across_processes(emulate: object) -> None:
    config = emulate("--hold-deg", "0", "--motor-sign", "-1")  # type: ignore[operator]
    out = subprocess.run([*GPCD, "jog", "--config", str(config), "--yes", "--json"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout)
    assert result["motor_sign"] == "flip" and result["encoder_sign"] == "ok"
    assert "motor.sign flip" in out.stderr


def test_probe_reads_the_sensors_and_leaves_the_motor_alone(emulate: object) -> None:
    config = emulate("--hold-deg", "2")  # type: ignore[operator]
    dac = Path(load(config).drivers.motor.options["path"])
    before = (dac.read_text(), dac.stat().st_mtime_ns)
    out = subprocess.run([*GPCD, "probe", "--config", str(config), "--duration", "0.5",
                          "--json"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    incl, enc = result["inclinometer"], result["encoder"]
    assert incl["samples"] > 20 and enc["samples"] > 20
    assert incl["last_deg"] == pytest.approx(2.0, abs=0.02)
    assert incl["fault"] is None and incl["counters"]["bad_bytes"] == 0
    assert (dac.read_text(), dac.stat().st_mtime_ns) == before


def test_probe_fails_on_a_silent_inclinometer(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    count = tmp_path / "count"
    count.write_text("7\n")
    config = tmp_path / "silent.yaml"
    config.write_text(f"""
drivers:
  inclinometer: {{kind: serial, port: {os.ttyname(slave)}}}
  encoder: {{kind: counter, path: {count}, ceiling: 65535}}
  motor: {{kind: none}}
""")
    try:
        status = gpcd_main(["probe", "--config", str(config), "--duration", "0.2", "--json"])
    finally:
        os.close(master)
        os.close(slave)
    captured = capsys.readouterr()
    assert status == 1
    assert "inclinometer: no valid sample" in captured.err
    assert json.loads(captured.out)["encoder"]["samples"] > 5


def test_jog_refuses_without_confirmation_or_with_a_large_torque(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
        ) -> None:
    monkeypatch.setattr(sys, "stdin", open(os.devnull))  # noqa: SIM115
    assert gpcd_main(["jog", "--config", str(ROOT / "config" / "rig.yaml")]) == 2
    assert "--yes" in capsys.readouterr().err
    assert gpcd_main(["jog", "--yes", "--torque-nm", "2"]) == 2
    err = capsys.readouterr().err
    assert "half the torque limit" in err and len(err.strip().splitlines()) == 1


def test_rig_config_loads_and_builds_without_io() -> None:
    config = load(ROOT / "config" / "rig.yaml")
    assert config.safety.arming == "manual"
    drivers = build_all(DriverContext.from_config(config, time.monotonic_ns))
    assert [type(d).__name__ for d in drivers.all()] == ["SerialInclinometer", "CounterEncoder",
                                                         "IioDac"]
    assert math.isclose(config.motor.torque_limit_nm, 2.5)


def test_jog_on_the_unheld_sim_refuses_sign_advice(capsys: pytest.CaptureFixture[str]) -> None:
    # The packaged sim starts at 18 deg and nothing holds it: it falls through the whole jog.
    assert gpcd_main(["jog", "--yes", "--json"]) == 1
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["held"] is False
    assert result["motor_sign"] == result["encoder_sign"] == "unknown"
    assert not any("flip" in a for a in result["advice"])
    assert "not held: hold the pendulum still and retry" in captured.err
    assert "flip" not in captured.err


def test_jog_on_the_unheld_emulator_refuses_sign_advice(tmp_path: Path) -> None:
    # No --hold-deg: the hand lets go as soon as the torque leaves zero, and the body falls.
    rec, _ = jog_on_emulator(tmp_path, EmulatorOptions())
    plant = Config().plant
    verdict = assess(rec, plant.i2, plant.inertia)
    assert not verdict.held and not verdict.ok
    assert verdict.motor_sign == verdict.encoder_sign == "unknown"
    assert verdict.advice[0].startswith("not held")


def _held_sim(monkeypatch: pytest.MonkeyPatch, stiffness_nm_per_rad: float) -> None:
    """The packaged sim, upright, with a compliant hand on the body (a spring and a damper)."""
    import sim.rig

    original = sim.rig.Plant

    def held_plant(*args: object, **kwargs: object) -> object:
        plant = original(*args, **kwargs)  # type: ignore[arg-type]
        damping = 2.0 * math.sqrt(stiffness_nm_per_rad * plant.inertia)
        plant.external_torque = lambda t_s: (-stiffness_nm_per_rad * plant.theta1
                                             - damping * plant.theta1_dot)
        return plant

    monkeypatch.setattr(sim.rig, "Plant", held_plant)


def test_jog_on_a_held_sim_gives_the_right_advice(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
        ) -> None:
    _held_sim(monkeypatch, 20.0)
    config = tmp_path / "held.yaml"
    config.write_text("sim: {initial_tilt_deg: 0}\n")
    assert gpcd_main(["jog", "--config", str(config), "--yes", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["held"] is True
    assert result["motor_sign"] == result["encoder_sign"] == "ok"
    assert result["accel_ratio"] == pytest.approx(1.0, rel=0.1)
    assert result["body_deflection_deg"] < 0  # against the positive pulse


def test_jog_aborts_on_n_at_the_prompt(capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import gpcd.commands.jog as jog_command

    class Terminal:
        def isatty(self) -> bool:
            return True

    driven: list[object] = []
    monkeypatch.setattr(sys, "stdin", Terminal())
    monkeypatch.setattr(jog_command, "jog", lambda *a: driven.append(a))
    for answer in ("n", "no", "N"):
        monkeypatch.setattr("builtins.input", lambda prompt, a=answer: a)
        assert gpcd_main(["jog"]) == 1
        assert "aborted" in capsys.readouterr().err
    assert driven == []  # the drivers were never opened: the motor was never driven


def test_probe_into_a_closed_pipe_ends_quietly() -> None:
    """``gpcd probe | head -1``: the reader goes away after one line; probe ends at its next
    line, exit 0, nothing on stderr (no traceback, no "Broken pipe")."""
    proc = subprocess.Popen([*GPCD, "probe", "--duration", "10"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()
    started = time.monotonic()
    status = proc.wait(timeout=20)
    assert first.startswith("t ") and "theta1" in first
    assert status == 0 and proc.stderr.read() == ""
    assert time.monotonic() - started < 5.0  # at the next line, not after --duration


def test_probe_runs_on_the_loop_and_reports_until_its_reader_goes(monkeypatch: pytest.MonkeyPatch
                                                                  ) -> None:
    """gpcd.tools.probe on the packaged sim: reports every 0.2 s; an exception of the report
    (a closed pipe) ends the probe with the drivers closed, the motor never written."""
    from drivers.none import NullMotor
    from gpcd.tools.probe import probe

    written: list[float] = []
    monkeypatch.setattr(NullMotor, "write", lambda self, torque_nm: written.append(torque_nm))
    reports: list[float] = []

    def report(t_s: float, stats: object, drivers: object) -> None:
        reports.append(t_s)
        if len(reports) == 3:
            raise BrokenPipeError

    with pytest.raises(BrokenPipeError):
        probe(Config(), 5.0, report)
    assert reports[0] < 0.2 and 0.4 <= reports[2] < 1.0  # room for a loaded machine
    stats = probe(Config(), 0.3)
    assert stats["inclinometer"].samples >= 10 and stats["encoder"].samples >= 10  # of 30
    assert stats["inclinometer"].fault is None
    assert set(written) <= {0.0}  # only the stand-in motor's zeros
