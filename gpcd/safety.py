"""Safety: the pure checks of a state, and the arming state machine (DESIGN.md §Safety).

disarmed → ``arm`` → idle → |θ1| < engage_tilt → running; any check failing latches "fault" with
its reason until ``reset``. Outside "running" the commanded torque is zero, and the tilt limit
does not apply (only a running controller can be in a tilt fault).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gpcd.config import SafetyConfig

DISARMED, IDLE, RUNNING, FAULT, STOPPING = range(5)
STATE_NAMES = ("disarmed", "idle", "running", "fault", "stopping")


@dataclass(frozen=True)
class Limits:
    """The thresholds of :func:`check`, in radians, rad/s and nanoseconds."""

    engage_tilt_rad: float
    max_tilt_rad: float
    max_wheel_speed_rad_s: float
    sensor_timeout_ns: int
    max_overruns: int

    @classmethod
    def from_config(cls, s: SafetyConfig) -> Limits:
        return cls(math.radians(s.engage_tilt_deg), math.radians(s.max_tilt_deg),
                   s.max_wheel_speed_rad_s, round(s.sensor_timeout_s * 1e9), s.max_overruns)


def check(limits: Limits, theta1: float, theta1_dot: float, theta2_dot: float,
          body_age_ns: int, wheel_age_ns: int, running: bool = True) -> str | None:
    """The reason the state is unsafe, or None. Ages: time since each sensor's last sample.

    The tilt limit applies only while ``running``: a body resting on its stop beyond
    ``max_tilt_deg`` with zero torque is not a fault, it waits outside the engage window. The
    sensor checks (non-finite, wheel speed, silence) hold in every state."""
    if not (math.isfinite(theta1) and math.isfinite(theta1_dot) and math.isfinite(theta2_dot)):
        return "non-finite state estimate"
    if running and abs(theta1) > limits.max_tilt_rad:
        return (f"tilt {math.degrees(theta1):.1f} deg beyond max_tilt_deg "
                f"{math.degrees(limits.max_tilt_rad):g}")
    if abs(theta2_dot) > limits.max_wheel_speed_rad_s:
        return (f"wheel speed {theta2_dot:.0f} rad/s beyond max_wheel_speed_rad_s "
                f"{limits.max_wheel_speed_rad_s:g}")
    if body_age_ns > limits.sensor_timeout_ns:
        return f"inclinometer silent for {body_age_ns * 1e-9:.3f} s"
    if wheel_age_ns > limits.sensor_timeout_ns:
        return f"encoder silent for {wheel_age_ns * 1e-9:.3f} s"
    return None


class Supervisor:
    """The arming state machine; ``state`` is one of the module's state constants."""

    __slots__ = ("state", "fault_reason")

    def __init__(self, armed: bool, fault_reason: str | None = None) -> None:
        self.state = IDLE if armed else DISARMED
        self.fault_reason: str | None = None
        if fault_reason is not None:
            self.latch(fault_reason)

    @property
    def state_name(self) -> str:
        return STATE_NAMES[self.state]

    def arm(self) -> bool:
        """disarmed → idle; False (and no change) in any other state."""
        if self.state != DISARMED:
            return False
        self.state = IDLE
        return True

    def engage_if(self, theta1: float, limits: Limits) -> None:
        """idle → running once the body is within the engage window."""
        if self.state == IDLE and abs(theta1) < limits.engage_tilt_rad:
            self.state = RUNNING

    def latch(self, reason: str) -> None:
        """Enter "fault" with ``reason``; the first reason is kept."""
        if self.state != FAULT:
            self.state = FAULT
            self.fault_reason = reason

    def reset(self) -> bool:
        """fault → disarmed (re-arming is a separate, deliberate step); False if not faulted."""
        if self.state != FAULT:
            return False
        self.state = DISARMED
        self.fault_reason = None
        return True

    def stop(self) -> None:
        if self.state != FAULT:
            self.state = STOPPING
