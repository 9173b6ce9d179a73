"""``motor``: the command chain from torque to volts, and its limit."""

from __future__ import annotations

from dataclasses import dataclass

from gpcd.configreader import Section


@dataclass(frozen=True)
class MotorConfig:
    """The command chain: volts = torque / torque_per_volt; torque limit = their product."""

    torque_per_volt: float = 0.25
    voltage_limit: float = 10.0
    sign: int = 1

    @property
    def torque_limit_nm(self) -> float:
        return self.torque_per_volt * self.voltage_limit


def read_motor(s: Section) -> MotorConfig:
    """The ``motor`` section."""
    d = MotorConfig()
    return MotorConfig(
        torque_per_volt=s.number("torque_per_volt", d.torque_per_volt, above=0.0, maxval=1e3),
        voltage_limit=s.number("voltage_limit", d.voltage_limit, above=0.0, maxval=1e3),
        sign=s.sign("sign", d.sign),
    )
