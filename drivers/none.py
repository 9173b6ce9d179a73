"""``kind: none`` motor: a dry run. Commands are recorded, nothing is driven."""

from __future__ import annotations

from drivers.base import DriverContext, MotorOutput
from gpcd.configreader import Section


class NullMotor(MotorOutput):
    """Accepts every command and drives nothing; ``last_torque_nm`` keeps the last one."""

    def __init__(self) -> None:
        self.last_torque_nm = 0.0

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> NullMotor:
        return cls()

    def write(self, torque_nm: float) -> None:
        self.last_torque_nm = torque_nm
