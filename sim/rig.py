"""One simulated rig shared by the three ``kind: sim`` drivers, advanced on an injected clock.

Whichever driver is called first in a cycle brings the plant up to the clock's time, holding the
last torque command over the interval (a zero-order hold, as a drive does). In ``gpcd simulate``
the clock is virtual and advances one period per cycle; in the daemon it is the monotonic clock,
so the loop's real timing acts on the simulated pendulum.
"""

from __future__ import annotations

import math

from drivers.base import Clock, DriverContext
from gpcd.config import Config
from sim.plant import Plant

_SHARED_KEY = "sim.rig"


class SimRig:
    """The plant of :mod:`sim.plant`, started at ``sim.initial_tilt_deg``, and its clock."""

    def __init__(self, config: Config, clock: Clock) -> None:
        self.clock = clock
        self.plant = Plant(
            config.plant,
            inertia_error=config.sim.inertia_error,
            torque_limit_nm=config.motor.torque_limit_nm,
            max_step_s=config.sim.max_step_s,
        )
        self.plant.set_state(theta1=math.radians(config.sim.initial_tilt_deg))
        self.start_ns = clock()
        self.synced_ns = self.start_ns

    @classmethod
    def shared(cls, ctx: DriverContext) -> SimRig:
        """The rig of this driver family, created by the first sim driver built."""
        rig = ctx.shared.get(_SHARED_KEY)
        if rig is None:
            rig = ctx.shared[_SHARED_KEY] = cls(ctx.config, ctx.clock)
        return rig  # type: ignore[no-any-return]

    def sync(self) -> int:
        """Advance the plant to the clock's present; returns that time [ns]."""
        now = self.clock()
        if now > self.synced_ns:
            self.plant.advance((now - self.synced_ns) * 1e-9)
            self.synced_ns = now
        return now
