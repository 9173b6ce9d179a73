"""One simulated rig shared by the three ``kind: sim`` drivers, advanced on an injected clock.

Whichever driver is called first in a cycle brings the plant up to the clock's time, holding the
last torque command over the interval (a zero-order hold, as a drive does). In ``gpcd simulate``
the clock is virtual and advances one period per cycle; in the daemon it is the monotonic clock,
so the loop's real timing acts on the simulated pendulum.

On the way to the clock's time the plant stops at every event — a sensor's sampling instant, a
disturbance starting or ending — so sensors sample at their own rates in plant time, whatever the
poll intervals, and a push begins exactly when it should.

The body is held at its start (``sim.initial_tilt_deg``, at rest) until the first torque command
(the zero a driver's open writes does not count), as an operator holds a rig's body until the
loop runs: the sensors sample it held, and the
disturbances are timed from that release. In ``gpcd simulate`` the first command comes at t = 0,
so nothing is held; in the daemon it comes at the loop's first cycle, after the drivers opened
and the law was built — time in which a released body would already fall (at 14°, 0.22 rad/s
by the first cycle, measured before this hold). The rig does not know the arming: with
``safety.arming: manual`` the body is let go at the loop's first cycle, disarmed, and falls while
the daemon waits for ``gpcd arm``, as an unheld rig would.
"""

from __future__ import annotations

import math

from drivers.base import Clock, DriverContext
from gpcd.config import SimConfig
from gpcd.model import PlantModel
from sim.disturbances import schedule
from sim.plant import Plant
from sim.sensors import NEVER_NS, DriveSim, EncoderSim, InclinometerSim

_SHARED_KEY = "sim.rig"


class SimRig:
    """The plant of :mod:`sim.plant`, started at ``sim.initial_tilt_deg``, its clock, its
    disturbances and — with ``sim.sensors: realistic`` — its sensor and drive models."""

    def __init__(self, plant: PlantModel, sim: SimConfig, torque_limit_nm: float,
                 clock: Clock) -> None:
        self.clock = clock
        realistic = sim.sensors == "realistic"
        model = sim.sensor_model
        torque_limit = torque_limit_nm
        if realistic:
            torque_limit = min(torque_limit, model.drive.torque_limit_nm)
        self.c1_nm = 0.0
        self.plant = Plant(
            plant,
            inertia_error=sim.inertia_error,
            torque_limit_nm=torque_limit,
            max_step_s=sim.max_step_s,
            external_torque=self._external_torque if sim.disturbances else None,
        )
        self.plant.set_state(theta1=math.radians(sim.initial_tilt_deg))
        self.base_inertia = self.plant.inertia
        self.base_ml = self.plant.ml
        self.start_ns = clock()
        self.synced_ns = self.start_ns
        self.command_nm = 0.0
        self.released_ns: int | None = None
        """When the first command released the body [ns]; None while it is held."""
        self.schedule = schedule(sim.disturbances)
        self.event_index = 0
        self.next_disturbance_ns = NEVER_NS
        self.inclinometer: InclinometerSim | None = None
        self.encoder: EncoderSim | None = None
        self.drive: DriveSim | None = None
        if realistic:
            import numpy as np  # only realistic sensors draw noise (gpcd zero needs none)

            rng = np.random.default_rng(sim.seed)
            self.inclinometer = InclinometerSim(model.inclinometer, rng, self.start_ns,
                                              self.plant.theta1)
            self.encoder = EncoderSim(model.encoder, self.start_ns)
            self.drive = DriveSim(model.drive)
        self.next_event_ns = self._next_event()

    @classmethod
    def shared(cls, ctx: DriverContext) -> SimRig:
        """The rig of this driver family, created by the first sim driver built."""
        rig = ctx.shared.get(_SHARED_KEY)
        if rig is None:
            rig = ctx.shared[_SHARED_KEY] = cls(ctx.plant, ctx.sim, ctx.motor.torque_limit_nm,
                                                ctx.clock)
        return rig  # type: ignore[no-any-return]

    def _external_torque(self, t_s: float) -> float:
        return self.c1_nm

    def _disturbance_time(self, index: int) -> int:
        times = self.schedule.times_ns
        released = self.released_ns
        return released + times[index] if released is not None and index < len(times) \
            else NEVER_NS

    def _next_event(self) -> int:
        t = self.next_disturbance_ns
        if self.inclinometer is not None and self.inclinometer.next_ns < t:
            t = self.inclinometer.next_ns
        if self.encoder is not None and self.encoder.next_ns < t:
            t = self.encoder.next_ns
        return t

    def _on_event(self, t_ns: int) -> None:
        plant = self.plant
        incl, enc = self.inclinometer, self.encoder
        if t_ns == self.next_disturbance_ns:
            s, i = self.schedule, self.event_index
            self.c1_nm = s.torque_nm[i]
            plant.inertia = self.base_inertia + s.inertia[i]
            plant.ml = self.base_ml + s.ml[i]
            plant.ml_lateral = s.ml_lateral[i]
            self.event_index = i + 1
            self.next_disturbance_ns = self._disturbance_time(i + 1)
        if incl is not None and t_ns == incl.next_ns:
            incl.tick(t_ns, plant.theta1)
        if enc is not None and t_ns == enc.next_ns:
            enc.tick(t_ns, plant.theta2)
        if self.drive is not None and self.drive.back_emf:
            # The back-EMF follows the wheel: re-evaluate the delivered torque at every event.
            plant.set_torque(self.drive.torque(self.command_nm, plant.theta2_dot))
        self.next_event_ns = self._next_event()

    def sync(self) -> int:
        """Advance the plant to the clock's present, through every event; returns that time [ns]."""
        now = self.clock()
        if now > self.synced_ns:
            plant = self.plant
            held = self.released_ns is None  # the body stays at its start: nothing to integrate
            while self.next_event_ns <= now:
                t = self.next_event_ns
                if t > self.synced_ns:
                    if not held:
                        plant.advance((t - self.synced_ns) * 1e-9)
                    self.synced_ns = t
                self._on_event(t)
            if now > self.synced_ns:
                if not held:
                    plant.advance((now - self.synced_ns) * 1e-9)
                self.synced_ns = now
        return now

    def command(self, torque_nm: float, release: bool = True) -> None:
        """Hold ``torque_nm`` [N m] on the wheel from now on, as the drive delivers it; the
        first command with ``release`` lets go of the body (call :meth:`sync` first)."""
        if release and self.released_ns is None:
            self.released_ns = self.synced_ns
            self.next_disturbance_ns = self._disturbance_time(0)
            self.next_event_ns = self._next_event()
        self.command_nm = torque_nm
        drive = self.drive
        if drive is None:
            self.plant.set_torque(torque_nm)
        else:
            self.plant.set_torque(drive.torque(torque_nm, self.plant.theta2_dot))
