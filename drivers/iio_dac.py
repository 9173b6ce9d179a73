"""``kind: iio-dac`` motor output: a Linux IIO DAC channel driving the drive's command input.

``path`` is ``/sys/bus/iio/devices/iio:deviceX/out_voltageN_raw``. IIO's convention:
millivolts = (raw + offset) × scale, with the scale from ``out_voltageN_scale`` or the shared
``out_voltage_scale`` and the offset from ``out_voltageN_offset`` or the shared
``out_voltage_offset`` (0 when absent); either may be given in the config instead. Command
volts = torque / motor.torque_per_volt × motor.sign; behind an amplifier of ``amplifier_gain``
(drive volts per DAC volt) centred on ``zero_raw`` — a unipolar DAC level-shifted to ± — the
DAC's millivolts are mV(zero_raw) + 1000 × volts / gain. The raw value is rounded and clamped
to ``raw_range``; ``zero()`` writes zero_raw (by default the raw of 0 V). One ``pwrite`` per
cycle on a kept descriptor. A channel whose ``out_voltageN_powerdown`` reads 1 is refused at
open: an output that is off is not 0 V.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

from drivers.base import DriverContext, DriverError, MotorOutput
from gpcd.configreader import Section

_CHANNEL = re.compile(r"^out_voltage(\d+)_raw$")


def raw_for_millivolts(millivolts: float, scale: float, offset: float, lo: int, hi: int) -> int:
    """The raw code for ``millivolts`` (not NaN) under IIO's mV = (raw + offset) × scale,
    clamped; clamped as a float first, so ±inf is a limit rather than an OverflowError."""
    raw = millivolts / scale - offset
    return lo if raw <= lo else hi if raw >= hi else round(raw)


def millivolts_for_raw(raw: int, scale: float, offset: float) -> float:
    """IIO's mV = (raw + offset) × scale."""
    return (raw + offset) * scale


class IioDac(MotorOutput):
    """Writes the raw code of the commanded voltage to ``out_voltageN_raw``."""

    def __init__(self, path: str, *, torque_per_volt: float, sign: int = 1,
                 raw_range: tuple[int, int] = (0, 4095), scale: float | None = None,
                 offset: float | None = None, zero_raw: int | None = None,
                 amplifier_gain: float = 1.0) -> None:
        self.path = path
        self.volts_per_nm = sign / torque_per_volt
        self.lo, self.hi = raw_range
        self.scale = scale
        self.offset = offset
        self.zero_raw_option = zero_raw
        self.zero_raw = 0
        self.zero_mv = 0.0
        self.mv_per_volt = 1000.0 / amplifier_gain
        self.fd = -1
        self.last_write_failed = False
        self.writes = 0
        self.last_raw = 0

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> IioDac:
        path = options.string("path", "/sys/bus/iio/devices/iio:device0/out_voltage0_raw")
        if _CHANNEL.match(Path(path).name) is None:
            raise options.error("path", f"must name an out_voltageN_raw file, not {path!r}")
        lo, hi = options.numbers("raw_range", (0, 4095), lengths=(2,))
        if lo != int(lo) or hi != int(hi) or hi <= lo:
            raise options.error("raw_range", f"must be two integers [low, high], not [{lo:g}, "
                                f"{hi:g}]")
        zero_raw = options.optional_integer("zero_raw", minval=int(lo), maxval=int(hi))
        if zero_raw in (lo, hi):
            # Zero torque at an end of the range leaves the DAC one direction of torque.
            raise options.error("zero_raw", f"{zero_raw} is an end of raw_range [{lo:g}, "
                                f"{hi:g}], so only one direction of torque can be commanded: "
                                "set zero_raw to the code giving 0 V at the drive (the middle "
                                "of the range behind a level-shifting amplifier) and "
                                "amplifier_gain to the drive volts per DAC volt")
        motor = ctx.motor
        return cls(path, torque_per_volt=motor.torque_per_volt, sign=motor.sign,
                   raw_range=(int(lo), int(hi)),
                   scale=options.optional_number("scale", above=0.0),
                   offset=options.optional_number("offset"), zero_raw=zero_raw,
                   amplifier_gain=options.number("amplifier_gain", 1.0, above=0.0))

    def _attribute(self, *names: str) -> float | None:
        folder = Path(self.path).parent
        for name in names:
            try:
                text = (folder / name).read_text().strip()
            except FileNotFoundError:
                continue
            except OSError as exc:
                raise DriverError(f"motor: cannot read {folder / name}: {exc.strerror}") from None
            try:
                value = float(text)
            except ValueError:
                raise DriverError(f"motor: {folder / name} holds {text!r}, not a number") from None
            if not math.isfinite(value):
                raise DriverError(f"motor: {folder / name} holds {text!r}")
            return value
        return None

    def open(self) -> None:
        match = _CHANNEL.match(Path(self.path).name)
        assert match is not None
        n = match.group(1)
        if self.scale is None:
            self.scale = self._attribute(f"out_voltage{n}_scale", "out_voltage_scale")
            if self.scale is None or self.scale <= 0:
                raise DriverError(f"motor: no usable out_voltage{n}_scale or out_voltage_scale "
                                  f"beside {self.path}: set drivers.motor.scale [mV per LSB]")
        if self.offset is None:
            self.offset = self._attribute(f"out_voltage{n}_offset", "out_voltage_offset") or 0.0
        if self.zero_raw_option is None:
            self.zero_raw = raw_for_millivolts(0.0, self.scale, self.offset, self.lo, self.hi)
            if self.zero_raw in (self.lo, self.hi):
                # 0 V at an end of the range: every torque of one sign would be clamped to zero
                raise DriverError(
                    f"motor: 0 V is code {self.zero_raw}, an end of raw_range for {self.path}: "
                    "the motor could turn one way only; set drivers.motor.zero_raw and "
                    "amplifier_gain for a unipolar DAC behind a level shifter")
        else:
            self.zero_raw = self.zero_raw_option
        self.zero_mv = millivolts_for_raw(self.zero_raw, self.scale, self.offset)
        powerdown = Path(self.path).parent / f"out_voltage{n}_powerdown"
        if self._attribute(powerdown.name) == 1.0:
            # A powered-down output is pulled to ground or floats: behind a level shifter that
            # is a full-scale command, so gpcd will not be the one to find out.
            raise DriverError(f"motor: {powerdown} is 1 (the DAC output is off, which is not "
                              f"0 V at the drive): write {self.zero_raw} to {Path(self.path).name}"
                              f", then 0 to {powerdown.name}")
        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            raise DriverError(f"motor: cannot open {self.path}: {exc.strerror}") from None

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def raw_for_torque(self, torque_nm: float) -> int:
        """The raw code commanding ``torque_nm`` (after open, which fixes scale and offset)."""
        if not math.isfinite(torque_nm):  # NaN or ±inf: a broken command, not a full-scale one
            return self.zero_raw
        volts = torque_nm * self.volts_per_nm
        mv = self.zero_mv + volts * self.mv_per_volt
        return raw_for_millivolts(mv, self.scale, self.offset, self.lo, self.hi)  # type: ignore[arg-type]

    def _write_raw(self, raw: int) -> None:
        if self.fd < 0:  # not open: nothing reaches the DAC
            self.last_write_failed = True
            return
        try:
            os.pwrite(self.fd, b"%d\n" % raw, 0)
        except OSError as exc:
            if self.fault_reason is None:
                self.fault_reason = f"motor {self.path} lost: {exc.strerror}"
            self.last_write_failed = True
            return
        self.last_write_failed = False
        self.last_raw = raw
        self.writes += 1

    def write(self, torque_nm: float) -> None:
        self._write_raw(self.raw_for_torque(torque_nm))

    def zero(self) -> None:
        self._write_raw(self.zero_raw)

    @property
    def zero_failed(self) -> bool:
        """The last write (the zero, on an exit path) did not reach the DAC; a transient error
        before it, which stays in :attr:`fault_reason`, does not count."""
        return self.last_write_failed

    def counters(self) -> dict[str, int]:
        return {"writes": self.writes, "raw": self.last_raw}
