"""``kind: sim`` drivers for the three roles, reading and driving one shared :class:`SimRig`.

With ``sim.sensors: ideal`` each poll returns the plant's exact angle, stamped now; with
``realistic`` the newest sample the rig's sensor model has delivered by now (:mod:`sim.sensors`),
or None when none arrived since the last poll.
"""

from __future__ import annotations

from drivers.base import NOTHING, DriverContext, Inclinometer, MotorOutput, Sample, WheelEncoder
from gpcd.configreader import Section
from sim.plant import Plant
from sim.rig import SimRig


class _SimSensor:
    def __init__(self, rig: SimRig) -> None:
        super().__init__()
        self.rig = rig

    @property
    def truth(self) -> Plant:
        """The plant itself, for the true-state columns of the telemetry."""
        return self.rig.plant


class SimInclinometer(_SimSensor, Inclinometer):
    """The body angle θ1 of the simulated plant."""

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> SimInclinometer:
        return cls(SimRig.shared(ctx))

    def _read(self, sample: Sample) -> int:
        rig = self.rig
        now = rig.sync()
        model = rig.inclinometer
        if model is None:
            sample.value = rig.plant.theta1
            return now
        return sample.stamp_ns if model.poll(now, sample) else NOTHING


class SimEncoder(_SimSensor, WheelEncoder):
    """The wheel angle θ2 (relative to the body) of the simulated plant."""

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> SimEncoder:
        return cls(SimRig.shared(ctx))

    def _read(self, sample: Sample) -> int:
        rig = self.rig
        now = rig.sync()
        model = rig.encoder
        if model is None:
            sample.value = rig.plant.theta2
            return now
        return sample.stamp_ns if model.poll(sample) else NOTHING


class SimMotor(MotorOutput):
    """Holds the commanded torque on the simulated wheel from now on."""

    def __init__(self, rig: SimRig) -> None:
        self.rig = rig
        self.writes = 0

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> SimMotor:
        return cls(SimRig.shared(ctx))

    def write(self, torque_nm: float) -> None:
        self.rig.sync()
        self.rig.command(torque_nm)
        self.writes += 1

    def zero(self) -> None:
        """Zero torque without letting go of a held body: the zero the drivers' open writes
        comes before the loop (:class:`sim.rig.SimRig`); only a command releases it."""
        self.rig.sync()
        self.rig.command(0.0, release=False)
        self.writes += 1

    def counters(self) -> dict[str, int]:
        return {"writes": self.writes}
