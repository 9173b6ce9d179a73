"""``kind: iio-dac`` motor on a temporary folder laid out like /sys/bus/iio/devices/iio:device0."""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import pytest
from drivertools import make

from drivers.base import DriverError
from drivers.iio_dac import IioDac, millivolts_for_raw, raw_for_millivolts
from gpcd.config import Config, MotorConfig
from gpcd.configreader import ConfigError


def iio_dir(tmp_path: Path, files: dict[str, str]) -> Path:
    d = tmp_path / "iio:device0"
    d.mkdir()
    (d / "out_voltage1_raw").write_text("0\n")
    for name, text in files.items():
        (d / name).write_text(text + "\n")
    return d / "out_voltage1_raw"


def dac(path: Path, /, *, torque_per_volt: float = 0.25, sign: int = 1,
        **options: object) -> IioDac:
    config = Config(motor=MotorConfig(torque_per_volt=torque_per_volt, sign=sign))
    drv = make("motor", "iio-dac", {"path": str(path), **options}, config=config)
    assert isinstance(drv, IioDac)
    return drv


def raw_of(path: Path) -> int:
    return int(path.read_text().split()[0])


def test_iio_convention_round_trips() -> None:
    assert millivolts_for_raw(1000, 2.5, -500) == 1250.0
    assert raw_for_millivolts(1250.0, 2.5, -500, 0, 4095) == 1000
    assert raw_for_millivolts(1e9, 2.5, 0, 0, 4095) == 4095
    assert raw_for_millivolts(-1e9, 2.5, 0, 0, 4095) == 0
    assert raw_for_millivolts(float("inf"), 2.5, 0, 0, 4095) == 4095
    assert raw_for_millivolts(float("-inf"), 2.5, 0, 0, 4095) == 0


def test_non_finite_torque_is_the_zero_code_and_huge_torque_saturates(tmp_path: Path) -> None:
    path = iio_dir(tmp_path, {"out_voltage1_scale": "4.8828125", "out_voltage1_offset": "-2048"})
    with dac(path) as drv:
        for torque in (float("inf"), float("-inf"), float("nan")):
            drv.write(100.0)
            drv.write(torque)  # never raises in the loop
            assert raw_of(path) == 2048, torque
        drv.write(1e308)  # finite, but its millivolts overflow to inf
        assert raw_of(path) == 4095
        drv.write(-1e308)
        assert raw_of(path) == 0
        assert drv.fault_reason is None


def test_bipolar_dac_with_offset(tmp_path: Path) -> None:
    # ±10 V over 12 bits: mV = (raw − 2048) × 4.8828125
    path = iio_dir(tmp_path, {"out_voltage1_scale": "4.8828125", "out_voltage1_offset": "-2048"})
    with dac(path, raw_range=[0, 4095]) as drv:
        drv.zero()
        assert raw_of(path) == 2048
        drv.write(0.5)  # 0.5 N m at 0.25 N m/V = 2 V = 409.6 LSB above zero
        assert raw_of(path) == 2048 + 410
        drv.write(-0.5)
        assert raw_of(path) == 2048 - 410
        drv.write(100.0)  # clamped to the DAC's range, never wrapped
        assert raw_of(path) == 4095
        drv.write(float("nan"))
        assert raw_of(path) == 2048
        assert drv.counters()["writes"] == 5


def test_shared_offset_when_the_channel_has_none(tmp_path: Path) -> None:
    # The IIO ABI allows out_voltage_offset shared by all channels, as out_voltage_scale.
    path = iio_dir(tmp_path, {"out_voltage_scale": "4.8828125", "out_voltage_offset": "-2048"})
    with dac(path) as drv:
        drv.zero()
        assert raw_of(path) == 2048
        drv.write(0.5)
        assert raw_of(path) == 2048 + 410
    # The channel's own offset wins over the shared one.
    (path.parent / "out_voltage1_offset").write_text("-1000\n")
    with dac(path) as drv:
        drv.zero()
        assert raw_of(path) == 1000


def test_shared_scale_sign_and_unipolar_zero(tmp_path: Path) -> None:
    # A unipolar 0–2.5 V DAC behind an amplifier: drive volts = 8 × (DAC volts − 1.25).
    path = iio_dir(tmp_path, {"out_voltage_scale": "0.6103515625"})  # 2500 mV / 4096
    with dac(path, sign=-1, zero_raw=2048, amplifier_gain=8.0) as drv:
        drv.zero()
        assert raw_of(path) == 2048
        drv.write(0.25)  # 1 V at the drive → −1 V with sign −1 → −125 mV at the DAC
        assert raw_of(path) == 2048 - round(125 / 0.6103515625)


def test_configured_scale_and_missing_scale(tmp_path: Path) -> None:
    path = iio_dir(tmp_path, {})
    with pytest.raises(DriverError, match="scale"):
        dac(path).open()
    with dac(path, scale=2.5, offset=-2000, raw_range=[0, 4000]) as drv:
        drv.zero()
        assert raw_of(path) == 2000


def test_a_powered_down_output_is_refused(tmp_path: Path) -> None:
    path = iio_dir(tmp_path, {"out_voltage1_scale": "1", "out_voltage1_powerdown": "1",
                              "out_voltage1_offset": "-2048"})
    with pytest.raises(DriverError, match="out_voltage1_powerdown is 1"):
        dac(path).open()
    (path.parent / "out_voltage1_powerdown").write_text("0\n")
    with dac(path) as drv:
        drv.zero()
        assert raw_of(path) == 2048


def test_lost_device_is_a_fault(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = iio_dir(tmp_path, {"out_voltage1_scale": "1", "out_voltage1_offset": "-2048"})
    with dac(path) as drv:
        drv.write(0.1)

        def gone(fd: int, data: bytes, offset: int) -> int:
            raise OSError(errno.ENODEV, os.strerror(errno.ENODEV))

        monkeypatch.setattr(os, "pwrite", gone)
        drv.write(0.1)  # never raises in the loop
        assert drv.fault_reason is not None and str(path) in drv.fault_reason


def test_open_failures_and_option_errors(tmp_path: Path) -> None:
    path = iio_dir(tmp_path, {"out_voltage1_scale": "1"})
    os.chmod(path, 0o444)
    if os.geteuid() != 0:  # root writes anyway
        with pytest.raises(DriverError, match="out_voltage1_raw"):
            dac(path).open()
    with pytest.raises(DriverError, match="nowhere"):
        dac(tmp_path / "nowhere" / "out_voltage0_raw", scale=1.0).open()
    cases: list[tuple[dict[str, Any], str]] = [
        ({"path": str(tmp_path / "in_voltage0_raw")}, "path"),
        ({"raw_range": [10, 5]}, "raw_range"),
        ({"zero_raw": 5000}, "zero_raw"),
        ({"zero_raw": 0}, "zero_raw"),  # a unipolar DAC's 0 V: one direction of torque only
        ({"zero_raw": 4095}, "zero_raw"),
        ({"scale": -1}, "scale"),
        ({"gain": 2}, "gain"),
    ]
    for options, key in cases:
        with pytest.raises(ConfigError) as info:
            dac(path, **options)
        assert info.value.key == f"drivers.motor.{key}"


def test_a_zero_after_a_transient_error_is_no_failed_zero(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """One EIO stays the driver's fault, but the zero written after it did reach the DAC: only a
    zero that failed is reported as failed (the daemon's exit status and latch go by it)."""
    path = iio_dir(tmp_path, {"out_voltage1_scale": "1", "out_voltage1_offset": "-2048"})
    with dac(path) as drv:
        real = os.pwrite

        def once(fd: int, data: bytes, offset: int) -> int:
            monkeypatch.setattr(os, "pwrite", real)
            raise OSError(errno.EIO, os.strerror(errno.EIO))

        monkeypatch.setattr(os, "pwrite", once)
        drv.write(0.1)
        assert drv.fault_reason is not None and drv.zero_failed
        drv.zero()
        assert drv.fault_reason is not None and not drv.zero_failed
        assert raw_of(path) == 2048


def test_gpcd_zero_fails_when_the_zero_did_not_go_out(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
        ) -> None:
    """ExecStopPost's zero is judged by zero_failed, not by a sticky fault reason alone."""
    from gpcd.cli import main as gpcd_main

    path = iio_dir(tmp_path, {"out_voltage1_scale": "1", "out_voltage1_offset": "-2048"})
    config = tmp_path / "rig.yaml"
    config.write_text(f"""
drivers:
  inclinometer: {{kind: serial, port: /dev/ttyNOPE0}}
  encoder: {{kind: counter, path: {tmp_path / "count"}}}
  motor: {{kind: iio-dac, path: "{path}"}}
""")
    monkeypatch.setattr(IioDac, "zero_failed", property(lambda self: True))
    assert gpcd_main(["zero", "--config", str(config)]) == 1
    assert "motor not zeroed" in capsys.readouterr().err


def test_gpcd_zero_writes_the_zero_code_without_a_daemon(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """systemd's ExecStopPost (after a SIGKILL) through this driver: 0 V, not raw 0."""
    from gpcd.cli import main as gpcd_main

    path = iio_dir(tmp_path, {"out_voltage1_scale": "4.8828125", "out_voltage1_offset": "-2048"})
    path.write_text("3900\n")  # the daemon died commanding +9 V
    config = tmp_path / "rig.yaml"
    config.write_text(f"""
drivers:
  inclinometer: {{kind: serial, port: /dev/ttyNOPE0}}
  encoder: {{kind: counter, path: {tmp_path / "count"}}}
  motor: {{kind: iio-dac, path: "{path}"}}
""")
    assert gpcd_main(["zero", "--config", str(config)]) == 0
    assert raw_of(path) == 2048
    assert "iio-dac" in capsys.readouterr().out


def test_a_derived_zero_code_at_an_end_of_the_range_is_refused(tmp_path: Path) -> None:
    """A unipolar DAC (no offset) without zero_raw: 0 V is code 0, so negative torques would all
    be clamped to 0 V — the motor could push one way only. Refused at open, naming the fix."""
    folder = tmp_path / "iio:device0"
    folder.mkdir()
    (folder / "out_voltage0_raw").write_text("0\n")
    (folder / "out_voltage0_scale").write_text("0.805664062\n")
    from drivers.base import DriverContext
    from drivers.registry import build
    from gpcd.config import parse

    text = ("drivers:\n  inclinometer: {kind: sim}\n  encoder: {kind: sim}\n"
            f"  motor: {{kind: iio-dac, path: '{folder / 'out_voltage0_raw'}', "
            "raw_range: [0, 4095]}\n  allow_mixed: true\n")
    config = parse(text, "t.yaml")
    motor = build(config.drivers.motor, "motor", DriverContext.from_config(config, lambda: 0))
    with pytest.raises(DriverError, match="one way only; set drivers.motor.zero_raw"):
        motor.open()
