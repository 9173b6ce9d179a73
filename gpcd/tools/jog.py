"""``gpcd jog``'s logic: a small torque pulse, the pendulum held, to check the encoder's and the
motor's sign against the model.

The model (DESIGN.md errata): with the body held, the wheel accelerates relative to the body at
θ̈2 = C2 / i2, in the direction of the torque; and the body, held lightly (a hand, a soft stop),
reacts against it: a positive C2 pushes it towards negative θ1. So the wheel's response checks
the product motor.sign × encoder.sign, and the body's reaction on the inclinometer (whose sign
``gpcd probe`` checked) tells the motor's sign by itself. The pulse is +T for ``--pulse-s``, then
−T as long to bring the wheel back to rest, then zero; zero on every way out.

A body that is not held (it drifts, or falls) moves without the pulse, and its motion would be
read as a reaction: the jog compares the body's motion during the pulse with its motion in two
quiet windows of the same length, before the pulse and after the braking pulse has settled, and
refuses to give any sign advice when the body moved in them ("not held").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Clock, DriverContext
from drivers.registry import Drivers, build_all
from gpcd.config import Config
from gpcd.errors import RuntimeFailure
from gpcd.runtime.loop import Loop, Waiter, sleep_then_spin

BASELINE_S = 0.3
"""The shortest still time before the pulse [s]; at least a quiet window (``--pulse-s``) long."""
SETTLE_S = 0.3
"""After the braking pulse, the time a held body takes to come back to rest [s]."""
MIN_RESPONSE = 0.2
"""Below this fraction of the model's wheel acceleration the wheel "did not respond"."""
MIN_DEFLECTION_DEG = 0.02
"""The smallest body reaction read as a sign (beside three times the baseline's deviation)."""
QUIET_SHARE = 0.25
"""A quiet window's body motion above this share of the pulse's (and above the noise) is "moved
without the pulse"."""
FREE_REACTION_SHARE = 2.0
"""A held body reacts less than a free one: a pulse motion above this multiple of the free
body's ½ (T / I) t² is more than the pulse's doing."""
NOT_HELD = "not held: hold the pendulum still and retry"


@dataclass
class Recording:
    """Samples of one jog: times [s] from its start, angles [rad]; phase boundaries [s]."""

    torque_nm: float
    pulse_s: float
    body_t: list[float] = field(default_factory=list)
    body: list[float] = field(default_factory=list)
    wheel_t: list[float] = field(default_factory=list)
    wheel: list[float] = field(default_factory=list)
    fault: str | None = None

    @property
    def pulse_start_s(self) -> float:
        """The pulse's start [s]: a quiet window and a little margin after the jog's start."""
        return max(BASELINE_S, self.pulse_s + 0.05)

    @property
    def pulse_end_s(self) -> float:
        return self.pulse_start_s + self.pulse_s

    @property
    def quiet_after_s(self) -> float:
        """The start of the quiet window after the braking pulse [s]."""
        return self.pulse_end_s + self.pulse_s + SETTLE_S

    @property
    def total_s(self) -> float:
        return self.quiet_after_s + self.pulse_s


class JogFailure(RuntimeFailure):
    """A jog that cannot be assessed: it stopped at a fault, or recorded too little."""


class _Pulse:
    """The jog as a :class:`gpcd.runtime.loop.Service`: each cycle reads both sensors and
    writes the pulse's torque; the slack ends the loop after :attr:`Recording.total_s` or at the
    first fault."""

    def __init__(self, drivers: Drivers, rec: Recording, period_ns: int,
                 max_wheel_speed_rad_s: float) -> None:
        self.drivers = drivers
        self.rec = rec
        self.period_ns = period_ns
        self.max_wheel_speed_rad_s = max_wheel_speed_rad_s
        self.start_ns = 0
        self.last_wheel: tuple[float, float] | None = None
        self.done = False

    def command(self, t: float) -> float:
        """The pulse's torque [N m] at ``t`` [s] from the jog's start: +T, then -T, then 0."""
        rec = self.rec
        if t < rec.pulse_start_s or t >= rec.pulse_end_s + rec.pulse_s:
            return 0.0
        return rec.torque_nm if t < rec.pulse_end_s else -rec.torque_nm

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        rec, d = self.rec, self.drivers
        if index == 0:
            self.start_ns = deadline_ns
        start = self.start_ns
        t = (deadline_ns - start) * 1e-9
        if t > rec.total_s:
            self.done = True
            return
        s1, s2 = d.inclinometer.poll(), d.encoder.poll()
        now = (wake_ns - start) * 1e-9
        if s1 is not None:
            rec.body_t.append((s1.stamp_ns - start) * 1e-9)
            rec.body.append(s1.value)
        if s2 is not None:
            wt, w = (s2.stamp_ns - start) * 1e-9, s2.value
            last = self.last_wheel
            limit = self.max_wheel_speed_rad_s
            if last is not None and wt > last[0] and abs(w - last[1]) / (wt - last[0]) > limit:
                rec.fault = f"wheel faster than {limit:g} rad/s"
            self.last_wheel = (wt, w)
            rec.wheel_t.append(wt)
            rec.wheel.append(w)
        rec.fault = (rec.fault or d.inclinometer.fault_reason or d.encoder.fault_reason
                     or d.motor.fault_reason)
        for name, times in (("inclinometer", rec.body_t), ("encoder", rec.wheel_t)):
            if now - (times[-1] if times else 0.0) > 0.2:
                rec.fault = rec.fault or f"{name} silent for 0.2 s"
        if rec.fault is not None:
            self.done = True
            return
        d.motor.write(self.command(t))

    def slack(self, next_deadline_ns: int) -> bool:
        return not self.done


def run_jog(drivers: Drivers, clock: Clock, wait: Waiter, *, torque_nm: float, pulse_s: float,
            period_s: float, max_wheel_speed_rad_s: float) -> Recording:
    """Drive the pulse and record both sensors every ``period_s`` [s] on a
    :class:`gpcd.runtime.loop.Loop` of ``clock`` and ``wait``; zero torque at the end, or at
    the first fault, silent sensor (0.2 s) or wheel faster than ``max_wheel_speed_rad_s``."""
    rec = Recording(torque_nm, pulse_s)
    period_ns = round(period_s * 1e9)
    try:
        Loop(period_ns, clock, wait).run(_Pulse(drivers, rec, period_ns, max_wheel_speed_rad_s))
    finally:
        drivers.motor.zero()
    return rec


@dataclass(frozen=True)
class Verdict:
    """What a jog shows: the signs to keep or flip ("ok", "flip", "unknown") and why."""

    wheel_accel_rad_s2: float
    expected_accel_rad_s2: float
    accel_ratio: float
    body_deflection_deg: float | None
    encoder_sign: str
    motor_sign: str
    advice: tuple[str, ...]
    held: bool = True

    @property
    def ok(self) -> bool:
        return self.held and self.encoder_sign == "ok" and self.motor_sign == "ok"


def _motion(t: np.ndarray, x: np.ndarray, start_s: float, end_s: float) -> float | None:
    """The body's range of motion [rad] over samples in [start_s, end_s), None if under 3."""
    window = x[(t >= start_s) & (t < end_s)]
    return float(window.max() - window.min()) if window.size >= 3 else None


def not_held(rec: Recording, inertia: float | None) -> str | None:
    """Why the body moved without the pulse (drifted or fell), or None when it held still.

    The motion [rad] during the pulse is compared with the motion in a quiet window of the same
    length before the pulse and one after the braking pulse has settled, and with what the
    pulse would do to a free body of inertia ``inertia`` [kg m²]: ½ (T / I) t² (not checked
    when ``inertia`` is None).
    """
    t, x = np.asarray(rec.body_t), np.asarray(rec.body)
    pulse = _motion(t, x, rec.pulse_start_s, rec.pulse_end_s)
    before = _motion(t, x, rec.pulse_start_s - rec.pulse_s, rec.pulse_start_s)
    after = _motion(t, x, rec.quiet_after_s, rec.total_s + 1.0)
    if pulse is None or before is None or after is None:
        return "too few inclinometer samples to tell whether the body was held"
    quiet = x[(t >= rec.pulse_start_s - rec.pulse_s) & (t < rec.pulse_start_s)]
    # The sensor's noise from second differences, which a smooth drift or fall hardly has.
    noise = float(np.diff(quiet, 2).std()) / math.sqrt(6.0) if quiet.size >= 5 else 0.0
    floor = max(math.radians(MIN_DEFLECTION_DEG), 6.0 * noise)
    for name, motion in (("before the pulse", before), ("after the pulse", after)):
        if motion > floor and motion > QUIET_SHARE * pulse:
            return f"the body moved {math.degrees(motion):.3f} deg {name} without torque"
    returned = abs(float(x[t >= rec.quiet_after_s].mean() - x[t < rec.pulse_start_s].mean()))
    if returned > floor and returned > QUIET_SHARE * pulse:
        return f"the body ended {math.degrees(returned):.3f} deg away from where it started"
    if inertia is None:
        return None
    free = 0.5 * abs(rec.torque_nm) / inertia * rec.pulse_s**2
    if pulse > floor and pulse > FREE_REACTION_SHARE * free:
        return (f"the body moved {math.degrees(pulse):.3f} deg during the pulse, more than a "
                f"free body would ({math.degrees(free):.3f} deg)")
    return None


def assess(rec: Recording, i2: float, inertia: float | None = None) -> Verdict:
    """Compare the recording with the model: θ̈2 = C2 / i2 with the body held, the body's
    reaction against C2. ``i2`` is the wheel's inertia [kg m²], ``inertia`` the body's about the
    pivot [kg m²] (see :func:`not_held`). A body that moved without the pulse gets no sign
    advice: both signs "unknown", ``held`` False."""
    expected = rec.torque_nm / i2
    t = np.asarray(rec.wheel_t)
    w = np.asarray(rec.wheel)
    window = (t >= rec.pulse_start_s + 0.02) & (t <= rec.pulse_end_s)
    if np.count_nonzero(window) < 5:
        raise JogFailure("jog: too few encoder samples during the pulse to fit")
    accel = 2.0 * float(np.polyfit(t[window] - rec.pulse_start_s, w[window], 2)[0])
    ratio = accel / expected
    bt = np.asarray(rec.body_t)
    b = np.asarray(rec.body)
    base = b[bt < rec.pulse_start_s]
    held = b[(bt >= rec.pulse_start_s + rec.pulse_s / 2) & (bt < rec.pulse_end_s)]
    deflection: float | None = None
    body_known = False
    if base.size >= 3 and held.size >= 3:
        deflection = math.degrees(float(held.mean() - base.mean()))
        noise = 3.0 * math.degrees(float(base.std()))
        body_known = abs(deflection) > max(noise, MIN_DEFLECTION_DEG)
    advice: list[str] = []
    if abs(ratio) < MIN_RESPONSE:
        advice.append(f"the wheel hardly moved ({ratio:.2f} of the model's acceleration): is "
                      "the drive enabled, and motor.torque_per_volt right?")
        return Verdict(accel, expected, ratio, deflection, "unknown", "unknown", tuple(advice))
    moved = not_held(rec, inertia)
    if moved is not None:
        return Verdict(accel, expected, ratio, deflection, "unknown", "unknown",
                       (f"{NOT_HELD} ({moved})",), held=False)
    wheel_with_torque = ratio > 0
    if body_known:
        assert deflection is not None
        motor_ok = deflection * rec.torque_nm < 0
        encoder_ok = wheel_with_torque == motor_ok
        motor_sign, encoder_sign = ("ok" if motor_ok else "flip"), ("ok" if encoder_ok else "flip")
    elif wheel_with_torque:
        motor_sign = encoder_sign = "unknown"
        advice.append("the wheel accelerated with the command, so motor.sign and encoder.sign "
                      "agree; the body did not react enough to tell whether both are right: "
                      "hold it more lightly, or use a larger --torque-nm")
    else:
        motor_sign = encoder_sign = "unknown"
        advice.append("the wheel accelerated against the command: flip one of motor.sign and "
                      "encoder.sign. Which: in gpcd probe, turn the wheel by hand in its "
                      "positive direction; if theta2 rises, flip motor.sign, else encoder.sign")
    if motor_sign == "flip":
        advice.append("flip motor.sign: the body reacted with the torque, not against it")
    if encoder_sign == "flip":
        advice.append("flip drivers.encoder.sign: the wheel turned against its reading")
    magnitude = abs(ratio)
    if not 0.5 <= magnitude <= 2.0:
        advice.append(f"the wheel's acceleration is {magnitude:.2f} of the model's: check "
                      "drivers.encoder.counts_per_rev, motor.torque_per_volt and plant.i2")
    return Verdict(accel, expected, ratio, deflection, encoder_sign, motor_sign, tuple(advice))


def jog(config: Config, torque_nm: float, pulse_s: float) -> Verdict:
    """Open the three drivers, run the pulse on the monotonic clock, assess it."""
    clock = time.monotonic_ns
    with build_all(DriverContext.from_config(config, clock)).opened() as drivers:
        rec = run_jog(drivers, clock, sleep_then_spin(clock), torque_nm=torque_nm,
                      pulse_s=pulse_s, period_s=config.controller.period_s,
                      max_wheel_speed_rad_s=config.safety.max_wheel_speed_rad_s)
    if rec.fault is not None:
        raise JogFailure(f"jog stopped at zero torque: {rec.fault}")
    return assess(rec, config.plant.i2, config.plant.inertia)
