"""One control cycle's work on the drivers: poll → controller step → motor write → record.

Shared by ``gpcd simulate`` (virtual clock), the daemon's loop and ``gpcd bench`` (monotonic
clock), all wired by :func:`wire`.
"""

from __future__ import annotations

from drivers.registry import Drivers
from gpcd.config import Config
from gpcd.controller import ControllerStep, make_step
from gpcd.gpc import Gain
from gpcd.runtime.telemetry import TelemetryRing
from gpcd.safety import Supervisor


class Cycle:
    """The per-cycle work on a set of drivers; allocates no containers.

    The ring has the true-state columns when the inclinometer knows the truth
    (:attr:`drivers.base.Inclinometer.truth`, the sim drivers)."""

    def __init__(self, drivers: Drivers, step: ControllerStep, torque_per_volt: float,
                 ring: TelemetryRing) -> None:
        self.inclinometer = drivers.inclinometer
        self.encoder = drivers.encoder
        self.motor = drivers.motor
        self.step = step
        self.supervisor = step.supervisor
        self.volts_per_nm = 1.0 / torque_per_volt
        self.ring = ring
        self.truth = drivers.inclinometer.truth
        self.u_nm = 0.0

    def control(self, now_ns: int) -> float:
        """Poll both sensors, run the step, write the motor; returns the torque written [N m].

        A driver's own fault (a vanished device) is latched before the step, so the torque
        written in the cycle that saw it is already zero.
        """
        incl, enc, motor = self.inclinometer, self.encoder, self.motor
        s1 = incl.poll()
        s2 = enc.poll()
        reason = incl.fault_reason or enc.fault_reason or motor.fault_reason
        if reason is not None:
            self.supervisor.latch(reason)
        u = self.step.step(s1, s2, now_ns)
        motor.write(u)
        self.u_nm = u
        return u

    def record(self, cycle: int, t_s: float, wake_latency_us: float, work_us: float) -> None:
        """Put this cycle's row into the telemetry ring."""
        st = self.step
        bad = self.inclinometer.bad_bytes + self.encoder.bad_bytes + self.motor.bad_bytes
        truth = self.truth
        if truth is None:
            self.ring.put(cycle, t_s, st.theta1, st.theta1_dot, st.estimator.theta2,
                          st.theta2_dot, self.u_nm, self.u_nm * self.volts_per_nm,
                          wake_latency_us, work_us, self.supervisor.state, bad,
                          excitation=st.excitation_nm, qp_fallbacks=st.qp_fallbacks)
        else:
            self.ring.put(cycle, t_s, st.theta1, st.theta1_dot, st.estimator.theta2,
                          st.theta2_dot, self.u_nm, self.u_nm * self.volts_per_nm,
                          wake_latency_us, work_us, self.supervisor.state, bad,
                          truth.theta1, truth.theta1_dot, truth.theta2_dot, st.excitation_nm,
                          st.qp_fallbacks)


def wire(config: Config, drivers: Drivers, gain: Gain, supervisor: Supervisor, *,
         ring_rows: int, now_ns: int, realtime: bool = False) -> Cycle:
    """The one wiring of simulate, the daemon and bench: ``config``'s controller step around
    ``gain`` (:func:`gpcd.controller.make_step`), reset at ``now_ns`` [ns], working on
    ``drivers`` into a telemetry ring of ``ring_rows`` rows, with the true-state columns only
    when the plant provides them; ``realtime`` for the loops on the monotonic clock (the
    daemon, bench: :func:`gpcd.controller.make_step`)."""
    step = make_step(config, gain, supervisor, realtime=realtime)
    step.reset(now_ns)
    ring = TelemetryRing(ring_rows, with_truth=drivers.inclinometer.truth is not None)
    return Cycle(drivers, step, config.motor.torque_per_volt, ring)
