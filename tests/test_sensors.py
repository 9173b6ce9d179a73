"""sim.sensors: the realistic inclinometer, encoder and drive, against closed forms."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from drivers.base import DriverContext, Sample
from drivers.registry import build_all
from gpcd.config import DriveModel, EncoderModel, InclinometerModel, parse
from gpcd.runtime.clock import VirtualClock
from sim.sensors import DriveSim, EncoderSim, InclinometerSim, NoiseBlock


def test_noise_blocks_are_the_generators_own_stream() -> None:
    block = NoiseBlock(np.random.default_rng(7), size=100)
    drawn = [block.next() for _ in range(350)]
    np.testing.assert_array_equal(drawn, np.random.default_rng(7).standard_normal(350))


def _sine_gain(model: InclinometerModel, freq_hz: float) -> tuple[float, list[float]]:
    """Feed sin(2π f t) at the sensor's ticks for 2 s; amplitude of the last second's samples."""
    sensor = InclinometerSim(model, np.random.default_rng(0), 0)
    sample = Sample()
    values = []
    while sensor.next_ns <= 2_000_000_000:
        t = sensor.next_ns
        sensor.tick(t, math.sin(2 * math.pi * freq_hz * t * 1e-9))
        if sensor.poll(t, sample) and sample.stamp_ns > 1_000_000_000:
            values.append(sample.value)
    return (max(values) - min(values)) / 2, values


@pytest.mark.parametrize("freq_hz, expected",
                         [(30.0, 1 / math.sqrt(2)), (3.0, 1 / math.hypot(1, 0.1))])
def test_inclinometer_is_a_first_order_low_pass_of_its_bandwidth(freq_hz: float,
                                                                 expected: float) -> None:
    model = InclinometerModel(rate_hz=1000.0, noise_deg=0.0, resolution_deg=0.0,
                              bandwidth_hz=30.0, latency_s=0.0)
    gain, _ = _sine_gain(model, freq_hz)
    assert gain == pytest.approx(expected, rel=0.01)  # |1 / (1 + j f / f_c)|


def test_inclinometer_latency_bias_resolution() -> None:
    model = InclinometerModel(rate_hz=100.0, noise_deg=0.0, resolution_deg=0.1,
                              bandwidth_hz=30.0, latency_s=0.004, bias_deg=1.234)
    sensor = InclinometerSim(model, np.random.default_rng(0), 0)
    sample = Sample()
    assert sensor.poll(0, sample)  # streamed before the run: taken at -10 ms, arrived at -6 ms
    assert sample.stamp_ns == -6_000_000
    sensor.tick(0, 0.0)
    assert not sensor.poll(3_999_999, sample)  # taken at 0, still in flight
    assert sensor.poll(4_000_000, sample)
    assert sample.stamp_ns == 4_000_000  # stamped on arrival, as a real driver stamps
    assert math.degrees(sample.value) == pytest.approx(1.2, abs=1e-9)  # bias, rounded to 0.1°
    assert not sensor.poll(5_000_000, sample)  # nothing new


def test_inclinometer_noise_has_the_configured_deviation() -> None:
    model = InclinometerModel(rate_hz=1000.0, noise_deg=0.05, resolution_deg=0.0, latency_s=0.0)
    sensor = InclinometerSim(model, np.random.default_rng(3), 0)
    sample = Sample()
    values = []
    for _ in range(4000):
        t = sensor.next_ns
        sensor.tick(t, 0.0)
        assert sensor.poll(t, sample)
        values.append(sample.value)
    assert math.degrees(float(np.std(values))) == pytest.approx(0.05, rel=0.05)


def test_encoder_counts_are_the_floor_of_the_angle() -> None:
    enc = EncoderSim(EncoderModel(counts_per_rev=500, rate_hz=100.0), 0)
    sample = Sample()
    step = 2 * math.pi / 500
    for theta2 in (0.0, 0.5 * step, 1.999 * step, -0.2 * step, 123.456):
        enc.tick(enc.next_ns, theta2)
        assert enc.poll(sample)
        assert sample.value == pytest.approx(step * math.floor(theta2 / step), abs=1e-12)
    assert not enc.poll(sample)


def test_drive_current_limit_and_back_emf() -> None:
    current = DriveSim(DriveModel(current_limit_a=30.0, torque_constant_nm_per_a=0.0276))
    assert current.torque(5.0, 100.0) == pytest.approx(0.828)
    assert current.torque(-0.3, 100.0) == pytest.approx(-0.3)
    volt = DriveSim(DriveModel(current_limit_a=30.0, back_emf=True, supply_v=48.0,
                               resistance_ohm=0.386, torque_constant_nm_per_a=0.0276))
    # Unsaturated: V = R u / k_t and I = (V − k_t ω) / R, so the torque is u − k_t² ω / R.
    assert volt.torque(0.2, 50.0) == pytest.approx(0.2 - 0.0276**2 * 50.0 / 0.386)
    # At standstill with a large command the supply voltage limits: I = 48 / 0.386 > 30 A → 30 A.
    assert volt.torque(10.0, 0.0) == pytest.approx(0.828)
    # Spinning fast, the supply is used up by the back-EMF: (48 − 0.0276·1500) / 0.386 A.
    assert volt.torque(10.0, 1500.0) == pytest.approx(0.0276 * (48 - 0.0276 * 1500) / 0.386)


REALISTIC = """
sim:
  initial_tilt_deg: 0
  sensors: realistic
  seed: 5
  sensor_model: {inclinometer: {rate_hz: 100, latency_s: 0.003}, encoder: {rate_hz: 250}}
"""


def _polled(every_ns: int, duration_ns: int) -> tuple[list[tuple[int, float]], int]:
    config = parse(REALISTIC, "t")
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(config, clock))
    got = []
    encoder_samples = 0
    while clock() < duration_ns:
        clock.advance(every_ns)
        s = drivers.inclinometer.poll()
        if s is not None:
            got.append((s.stamp_ns, s.value))
        if drivers.encoder.poll() is not None:
            encoder_samples += 1
    return got, encoder_samples


def test_sensor_rates_follow_plant_time_not_the_polls() -> None:
    fine, fine_enc = _polled(500_000, 1_000_000_000)
    coarse, _ = _polled(7_300_000, 1_000_000_000)  # irregular against the 10 ms sample period
    # taken at -10 (streamed before the run), 0, 10, … 990 ms, each arriving 3 ms later
    assert len(fine) == 101
    assert fine_enc == 251  # taken at 0, 4, … 1000 ms (the one at -4 ms replaced by 0's)
    assert [t for t, _ in fine] == [k * 10_000_000 + 3_000_000 for k in range(-1, 100)]
    # A slow poller sees the newest of the same samples, never different ones.
    assert set(coarse) <= set(fine)
    assert len(coarse) == len({t for t, _ in coarse})


@pytest.mark.parametrize("latency_s", [0.0, 0.005, 0.013])
def test_the_stream_exists_before_the_run(latency_s: float) -> None:
    """As on a rig, whose inclinometer streams before the loop starts with the body held at its
    start tilt: the first poll, at the start, finds the sample taken one latency (or more)
    before it, of the start tilt; the samples taken within the last latency arrive on time."""
    model = InclinometerModel(rate_hz=100.0, noise_deg=0.0, resolution_deg=0.0,
                              latency_s=latency_s)
    sensor = InclinometerSim(model, np.random.default_rng(0), 1_000_000_000, math.radians(18.0))
    sample = Sample()
    assert sensor.poll(1_000_000_000, sample)
    assert math.degrees(sample.value) == pytest.approx(18.0)
    taken = sample.stamp_ns - round(latency_s * 1e9)
    assert 1_000_000_000 - 10_000_000 - round(latency_s * 1e9) <= taken <= (
        1_000_000_000 - round(latency_s * 1e9))
    late = [sensor.poll(t, sample) for t in range(1_000_000_001, 1_000_000_000
                                                  + round(latency_s * 1e9) + 1, 1_000_000)]
    assert sum(late) == int(latency_s * 1e9) // 10_000_000  # the ones in flight
    enc = EncoderSim(EncoderModel(), 1_000_000_000)
    assert enc.poll(sample) and sample.value == 0.0 and sample.stamp_ns < 1_000_000_000


def test_the_first_command_is_at_the_first_cycle_with_realistic_sensors() -> None:
    """Realistic sensors and ideal ones both command at cycle 0 (no period lost at the start)."""
    from gpcd.tools.simulate import run

    for sensors in ("ideal", "realistic"):
        r = run(parse(f"sim: {{sensors: {sensors}, initial_tilt_deg: 10}}\n", "t"), 0.05)
        assert r.columns["u"][0] != 0.0, sensors


def test_the_same_seed_gives_the_same_samples_and_another_seed_does_not() -> None:
    a, _ = _polled(1_000_000, 200_000_000)
    b, _ = _polled(1_000_000, 200_000_000)
    assert a == b
    other = parse(REALISTIC.replace("seed: 5", "seed: 6"), "t")
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(other, clock))
    clock.advance(3_000_000)
    s = drivers.inclinometer.poll()
    assert s is not None and s.value != a[0][1]


def test_ideal_sensors_are_exact_and_stamped_now() -> None:
    config = parse("sim: {initial_tilt_deg: 3}", "t")
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(config, clock))
    clock.advance(1_234_567)
    s = drivers.inclinometer.poll()
    truth = drivers.inclinometer.truth  # type: ignore[attr-defined]
    assert s is not None and s.stamp_ns == 1_234_567 and s.value == truth.theta1


def test_the_phase_of_the_low_pass_matches_the_closed_form() -> None:
    # A second, independent look at the filter: the phase lag at the bandwidth is 45°.
    model = InclinometerModel(rate_hz=1000.0, noise_deg=0.0, resolution_deg=0.0,
                              bandwidth_hz=30.0, latency_s=0.0)
    _, values = _sine_gain(model, 30.0)
    t = np.arange(len(values)) * 1e-3 + 1.001
    phasor = np.sum(np.asarray(values) * np.exp(-2j * np.pi * 30.0 * t)) * 2 / len(values)
    # sin(ωt) = Im(e^{jωt}): the response −j H e^{jωt}/… has phase arg(H) − 90°.
    lag = cmath.phase(phasor) + math.pi / 2
    assert math.degrees(lag) == pytest.approx(-45.0, abs=1.5)


def test_a_realistic_rig_cycle_keeps_no_allocations() -> None:
    # The per-cycle path with the models on: sensors at their rates, drive, pushes and a mass,
    # and the Kalman estimator; noise blocks are refilled on the way (4096 draws each).
    from gpcd.controller import make_step
    from gpcd.gain import gain_for
    from gpcd.runtime.cycle import Cycle
    from gpcd.runtime.telemetry import TelemetryRing
    from gpcd.safety import Supervisor

    config = parse("""
estimator: {kind: kalman}
sim:
  initial_tilt_deg: 1
  sensors: realistic
  sensor_model: {inclinometer: {rate_hz: 1000}}
  disturbances:
    - {kind: impulse, start_s: 5, duration_s: 0.1, torque_nm: 0.2}
    - {kind: mass, start_s: 20, mass_kg: 0.1, distance_m: 0.1, angle_deg: 20}
""", "t")
    clock = VirtualClock()
    drivers = build_all(DriverContext.from_config(config, clock))
    step = make_step(config, gain_for(config), Supervisor(armed=True))
    cycle = Cycle(drivers, step, config.motor.torque_per_volt, TelemetryRing(16, True))
    step.reset(0)

    def run(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            clock.sleep_until(k * 10_000_000)
            cycle.control(k * 10_000_000)
            cycle.record(k, k * 0.01, 0.0, 0.0)

    run(0, 1000)
    import sys

    before = sys.getallocatedblocks()
    run(1000, 5000)
    assert sys.getallocatedblocks() - before < 50
    assert step.supervisor.fault_reason is None


@pytest.mark.parametrize("text, key", [
    ("sim: {sensors: noisy}", "sim.sensors"),
    ("sim: {sensor_model: {inclinometer: {rate: 100}}}", "sim.sensor_model.inclinometer.rate"),
    ("sim: {sensor_model: {inclinometer: {bandwidth_hz: 0}}}",
     "sim.sensor_model.inclinometer.bandwidth_hz"),
    ("sim: {sensor_model: {inclinometer: {noise_deg: -0.1}}}",
     "sim.sensor_model.inclinometer.noise_deg"),
    ("sim: {sensor_model: {encoder: {counts_per_rev: 0}}}",
     "sim.sensor_model.encoder.counts_per_rev"),
    ("sim: {sensor_model: {drive: {back_emf: 1}}}", "sim.sensor_model.drive.back_emf"),
    ("sim: {sensor_model: {motor: {}}}", "sim.sensor_model.motor"),
    ("estimator: {kind: kalman, process_noise_nm: 0}", "estimator.process_noise_nm"),
    ("estimator: {kind: ukf}", "estimator.kind"),
    ("controller: {kind: mpc}", "controller.kind"),
])
def test_bad_sensor_model_and_kinds_are_refused_by_dotted_name(text: str, key: str) -> None:
    from gpcd.configreader import ConfigError

    with pytest.raises(ConfigError) as info:
        parse(text, "t.yaml")
    assert info.value.key == key


def test_sensor_model_defaults_are_documented_values() -> None:
    m = parse("{}", "t").sim.sensor_model
    assert (m.inclinometer.rate_hz, m.inclinometer.bandwidth_hz, m.encoder.counts_per_rev) == (
        100.0, 30.0, 2000)
    assert m.drive.torque_limit_nm == pytest.approx(30 * 0.0276)
    assert parse("{}", "t").sim.sensors == "ideal"
