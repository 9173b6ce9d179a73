"""sim.drivers with ``sim.sensors: ideal``: three roles sharing one plant, advanced on an injected
clock with the last torque held — checked against a :class:`sim.plant.Plant` driven by hand."""

from __future__ import annotations

import math

import pytest

from drivers.base import DriverContext, Inclinometer, MotorOutput, WheelEncoder
from drivers.registry import build_all
from gpcd.config import Config, parse
from gpcd.runtime.clock import VirtualClock
from sim.plant import Plant

MS = 1_000_000


def ideal(extra: str = "") -> Config:
    return parse("sim:\n  sensors: ideal\n" + extra, "<test>")


def test_roles_share_one_plant_started_at_the_initial_tilt() -> None:
    clock = VirtualClock(5 * MS)
    d = build_all(DriverContext.from_config(ideal("  initial_tilt_deg: -7.5\n"), clock))
    assert isinstance(d.inclinometer, Inclinometer)
    assert isinstance(d.encoder, WheelEncoder)
    assert isinstance(d.motor, MotorOutput)
    assert d.inclinometer.rig is d.encoder.rig is d.motor.rig  # type: ignore[attr-defined]
    s = d.inclinometer.poll()
    assert s is not None
    assert (s.value, s.stamp_ns) == (math.radians(-7.5), 5 * MS)
    w = d.encoder.poll()
    assert w is not None and (w.value, w.stamp_ns) == (0.0, 5 * MS)


def test_held_torque_between_polls_matches_a_plant_by_hand() -> None:
    """Write u, let the clock run 10 ms, poll: the plant has moved exactly as a Plant with that
    torque held over 10 ms (ZOH), then the next command over the next 10 ms."""
    config = ideal()
    clock = VirtualClock()
    d = build_all(DriverContext.from_config(config, clock))
    ref = Plant(config.plant, torque_limit_nm=2.5)
    ref.set_state(theta1=math.radians(18.0))
    for u in (0.8, -1.3, 0.2):
        d.inclinometer.poll()
        d.motor.write(u)
        ref.set_torque(u)
        clock.advance(10 * MS)
        ref.advance(0.010)
    body, wheel = d.inclinometer.poll(), d.encoder.poll()
    assert body is not None and wheel is not None
    assert body.value == pytest.approx(ref.theta1, rel=1e-14)
    assert wheel.value == pytest.approx(ref.theta2, rel=1e-14)
    assert body.stamp_ns == wheel.stamp_ns == 30 * MS
    truth = d.inclinometer.truth  # type: ignore[attr-defined]
    assert truth.theta2_dot == pytest.approx(ref.theta2_dot, rel=1e-14)
    assert abs(wheel.value) > 0.01


def test_motor_torque_is_limited_by_the_motor_config() -> None:
    """torque limit = torque_per_volt × voltage_limit (0.5 × 2 = 1 N m)."""
    config = ideal("motor: {torque_per_volt: 0.5, voltage_limit: 2.0}\n")
    d = build_all(DriverContext.from_config(config, VirtualClock()))
    d.motor.write(5.0)
    assert d.motor.rig.plant.torque_nm == 1.0  # type: ignore[attr-defined]
    d.motor.zero()
    assert d.motor.rig.plant.torque_nm == 0.0  # type: ignore[attr-defined]


def test_inertia_error_reaches_the_plant_only() -> None:
    config = ideal("  inertia_error: 0.45\n")
    d = build_all(DriverContext.from_config(config, VirtualClock()))
    assert d.inclinometer.truth.inertia == pytest.approx(  # type: ignore[attr-defined]
        1.45 * config.plant.inertia, rel=1e-15)
    assert config.plant.inertia == Config().plant.inertia


def test_counters_and_a_fresh_stamp_per_poll() -> None:
    clock = VirtualClock()
    d = build_all(DriverContext.from_config(ideal(), clock))
    for _ in range(3):
        d.inclinometer.poll()
        d.motor.write(0.0)
        clock.advance(MS)
    assert d.inclinometer.counters() == {"samples": 3}
    assert d.motor.counters() == {"writes": 3}
    s = d.inclinometer.poll()
    assert s is not None and s.stamp_ns == 3 * MS


def test_the_body_is_held_at_its_start_until_the_first_command() -> None:
    """Drivers opened 50 ms before the loop's first cycle (the daemon builds the law meanwhile):
    the body is still at its start tilt, at rest, when the first cycle reads it; released by the
    first command, it falls from there, and a push is timed from that release."""
    config = ideal("  initial_tilt_deg: 14\n  disturbances:\n"
                   "    - {kind: impulse, start_s: 0.02, duration_s: 0.01, torque_nm: 5}\n")
    clock = VirtualClock()
    d = build_all(DriverContext.from_config(config, clock))
    truth = d.inclinometer.truth  # type: ignore[attr-defined]
    d.motor.zero()  # what the drivers' open writes: not a command, the body stays held
    clock.advance(50 * MS)
    body = d.inclinometer.poll()
    assert body is not None and body.value == math.radians(14.0) and truth.theta1_dot == 0.0
    d.motor.write(0.0)  # the first command: released at 50 ms
    ref = Plant(config.plant, torque_limit_nm=2.5)
    ref.set_state(theta1=math.radians(14.0))
    clock.advance(20 * MS)
    ref.advance(0.020)
    d.inclinometer.poll()
    assert truth.theta1 == pytest.approx(ref.theta1, rel=1e-12)  # no push yet: it starts now
    assert truth.theta1_dot == pytest.approx(ref.theta1_dot, rel=1e-12)
    clock.advance(10 * MS)
    ref.advance(0.010)
    d.inclinometer.poll()
    assert truth.theta1_dot > ref.theta1_dot + 0.5  # 5 N m for 10 ms: ~1 rad/s more
