"""sim.disturbances: the schedule, and the plant's response to pushes, loads and masses."""

from __future__ import annotations

import math

import pytest

from drivers.base import DriverContext
from drivers.registry import build_all
from gpcd.config import Disturbance, parse
from gpcd.configreader import ConfigError
from gpcd.model import PlantParams
from gpcd.runtime.clock import VirtualClock
from sim.disturbances import parse_push, schedule


def test_schedule_merges_and_accumulates_events() -> None:
    s = schedule((Disturbance("impulse", 1.0, 0.5, 2.0),
                  Disturbance("constant", 1.5, torque_nm=0.3),
                  Disturbance("mass", 1.0, mass_kg=0.5, distance_m=0.2, angle_deg=30.0)))
    assert s.times_ns == (1_000_000_000, 1_500_000_000)
    assert s.torque_nm == pytest.approx((2.0, 0.3))  # the push ends as the load begins
    assert s.inertia == pytest.approx((0.5 * 0.04, 0.5 * 0.04))
    assert s.ml == pytest.approx((0.1 * math.cos(math.radians(30)),) * 2)
    assert s.ml_lateral == pytest.approx((0.1 * 0.5,) * 2)


def _rig(yaml: str) -> tuple[VirtualClock, object]:
    """Sim drivers at t = 0, the body released there by a first command of 0 N m (the loop's
    first cycle: until then the rig holds it, and the disturbances are timed from it)."""
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(parse(yaml, "t"), clock))
    drivers.motor.write(0.0)
    return clock, drivers


def test_a_push_gives_the_body_the_momentum_of_the_linearised_eq1() -> None:
    # Upright, zero wheel torque: I θ̈1 = m̄l g θ1 + C1 for small θ1, so from rest a push C1 of
    # duration d gives θ̇1(d) = (C1 / I) sinh(ω d) / ω with ω = √(m̄l g / I).
    clock, drivers = _rig("sim: {initial_tilt_deg: 0, disturbances: "
                          "[{kind: impulse, start_s: 0.2, duration_s: 0.05, torque_nm: 0.4}]}")
    plant = drivers.inclinometer.truth  # type: ignore[attr-defined]
    clock.advance(200_000_000)
    drivers.inclinometer.poll()  # type: ignore[attr-defined]
    assert plant.theta1_dot == 0.0  # nothing before the push
    clock.advance(50_000_000)
    drivers.inclinometer.poll()  # type: ignore[attr-defined]
    p = PlantParams()
    w = p.unstable_pole
    assert plant.theta1_dot == pytest.approx(0.4 / p.inertia * math.sinh(w * 0.05) / w, rel=1e-4)


def test_an_added_mass_changes_inertia_and_gravity_torque_like_a_point_mass() -> None:
    clock, drivers = _rig("sim: {initial_tilt_deg: 3, disturbances: "
                          "[{kind: mass, start_s: 0.01, mass_kg: 0.4, distance_m: 0.15, "
                          "angle_deg: -40}]}")
    plant = drivers.inclinometer.truth  # type: ignore[attr-defined]
    clock.advance(20_000_000)
    drivers.inclinometer.poll()  # type: ignore[attr-defined]
    p = PlantParams()
    theta = 0.07
    acc1, _ = plant.accelerations(0.0, theta)
    m, d, phi = 0.4, 0.15, math.radians(-40)
    torque = p.ml * p.g * math.sin(theta) + m * p.g * d * math.sin(theta + phi)
    assert acc1 == pytest.approx(torque / (p.inertia + m * d * d), rel=1e-12)


def test_a_constant_load_holds_from_its_start() -> None:
    clock, drivers = _rig("sim: {initial_tilt_deg: 0, disturbances: "
                          "[{kind: constant, start_s: 0.1, torque_nm: -0.2}]}")
    plant = drivers.inclinometer.truth  # type: ignore[attr-defined]
    clock.advance(99_999_999)
    drivers.inclinometer.poll()  # type: ignore[attr-defined]
    assert plant.accelerations(plant.t, 0.0)[0] == 0.0
    clock.advance(1)  # from start_s on, inclusive
    drivers.inclinometer.poll()  # type: ignore[attr-defined]
    assert plant.accelerations(plant.t, 0.0)[0] == pytest.approx(-0.2 / PlantParams().inertia)


@pytest.mark.parametrize("text, key", [
    ("sim: {disturbances: [{kind: push}]}", "sim.disturbances[0].kind"),
    ("sim: {disturbances: [{kind: impulse, torque: 1}]}", "sim.disturbances[0].torque"),
    ("sim: {disturbances: [{kind: impulse, duration_s: 0}]}", "sim.disturbances[0].duration_s"),
    ("sim: {disturbances: [{kind: mass, mass_kg: 0.1, start_s: -1}]}",
     "sim.disturbances[0].start_s"),
    ("sim: {disturbances: {kind: mass}}", "sim.disturbances"),
    ("sim: {disturbances: [{kind: impulse}, {kind: constant, mass_kg: 1}]}",
     "sim.disturbances[1].mass_kg"),
])
def test_bad_disturbances_are_refused_by_dotted_name(text: str, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse(text, "t.yaml")
    assert info.value.key == key


def test_push_parsing() -> None:
    """``gpcd emulate --push AT_S:TORQUE_NM[:DURATION_S]``: an impulse entry, 0.1 s by default."""
    assert parse_push("8:0.5") == Disturbance("impulse", start_s=8.0, duration_s=0.1,
                                              torque_nm=0.5)
    assert parse_push("12:-0.3:0.05") == Disturbance("impulse", start_s=12.0, duration_s=0.05,
                                                     torque_nm=-0.3)
    for bad in ("8", "x:1", "-1:0.5", "1:0.5:0", "1:nan"):
        with pytest.raises(ValueError):
            parse_push(bad)


def test_the_torque_in_force_at_a_time() -> None:
    """A push holds over [start, start + duration); a load from its start on."""
    s = schedule((parse_push("1:0.5:0.1"), Disturbance("constant", start_s=2.0, torque_nm=0.2)))
    assert [s.torque_at(t) for t in (0.0, 0.999, 1.0, 1.05, 1.1, 1.5, 2.0, 9.0)] == \
        [0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.2, 0.2]
    assert s.index(0) == -1 and s.index(round(2e9)) == len(s.times_ns) - 1
