"""gpcd.estimator, each ``estimator.kind`` against an independent computation: ``difference``
(paper §5.1), backward differences checked against the arithmetic of the samples fed in;
``filtered``, the difference through a discrete low-pass; ``kalman``, the filter of eq (3) with the
wheel angle appended, against scipy's ZOH and the Riccati recursion; and, for every kind, an
``update`` that allocates nothing."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from drivers.base import Sample
from gpcd.config import EstimatorConfig, parse
from gpcd.estimator import (
    DifferenceChannel,
    DifferenceEstimator,
    FilteredEstimator,
    KalmanEstimator,
    kalman_design,
    make_estimator,
)
from gpcd.model import PlantParams
from gpcd.tools import simulate

PERIOD_NS = 1_000_000


def sample(value: float, stamp_ns: int) -> Sample:
    s = Sample()
    s.value = value
    s.stamp_ns = stamp_ns
    return s


def test_rate_is_zero_until_two_samples() -> None:
    """One sample gives the angle and a rate of 0; the second gives (Δθ / Δt)."""
    ch = DifferenceChannel()
    ch.reset(1_000)
    assert (ch.value, ch.rate, ch.stamp_ns) == (0.0, 0.0, 1_000)
    ch.update(sample(0.3, 2_000_000))
    assert (ch.value, ch.rate, ch.stamp_ns) == (0.3, 0.0, 2_000_000)
    ch.update(sample(0.31, 12_000_000))
    assert ch.value == 0.31
    assert ch.rate == pytest.approx((0.31 - 0.3) / 0.010, rel=1e-12)


def test_rate_uses_the_stamps_not_the_call_count() -> None:
    """Uneven sample spacing: each rate is over its own interval."""
    ch = DifferenceChannel()
    ch.reset(0)
    for value, stamp in ((1.0, 0), (1.5, 5_000_000), (0.5, 25_000_000)):
        ch.update(sample(value, stamp))
    assert ch.rate == pytest.approx((0.5 - 1.5) / 0.020, rel=1e-12)


def test_no_new_sample_holds_value_and_rate() -> None:
    """None (nothing new this cycle) keeps the last value, rate and stamp."""
    ch = DifferenceChannel()
    ch.reset(0)
    ch.update(sample(0.0, 0))
    ch.update(sample(0.02, 10_000_000))
    before = (ch.value, ch.rate, ch.stamp_ns)
    for _ in range(3):
        ch.update(None)
    assert (ch.value, ch.rate, ch.stamp_ns) == before
    assert before[1] == pytest.approx(2.0)


@pytest.mark.parametrize("stamp_ns", [10_000_000, 9_000_000])
def test_stamp_that_does_not_advance_is_ignored(stamp_ns: int) -> None:
    """A repeated or earlier stamp carries no new information: nothing changes (no 1/0)."""
    ch = DifferenceChannel()
    ch.reset(0)
    ch.update(sample(0.0, 0))
    ch.update(sample(0.02, 10_000_000))
    ch.update(sample(0.9, stamp_ns))
    assert (ch.value, ch.stamp_ns) == (0.02, 10_000_000)
    assert ch.rate == pytest.approx(2.0)
    ch.update(sample(0.05, 20_000_000))
    assert ch.rate == pytest.approx((0.05 - 0.02) / 0.010)


def test_reset_forgets_the_history() -> None:
    """After reset the next sample is again a first one (rate 0), and the stamp is ``now``."""
    ch = DifferenceChannel()
    ch.reset(0)
    ch.update(sample(0.0, 0))
    ch.update(sample(1.0, 10_000_000))
    ch.reset(50_000_000)
    assert (ch.value, ch.rate, ch.stamp_ns) == (0.0, 0.0, 50_000_000)
    ch.update(sample(2.0, 60_000_000))
    assert (ch.value, ch.rate) == (2.0, 0.0)


def test_estimator_differences_body_and_wheel_separately() -> None:
    """θ1, θ̇1 from the inclinometer and θ2, θ̇2 from the encoder, each on its own stamps; a
    silent encoder does not stop the body's estimate."""
    est = DifferenceEstimator()
    est.reset(0)
    est.update(sample(0.1, 0), sample(5.0, 0), 0.0)
    est.update(sample(0.09, 10_000_000), sample(6.0, 10_000_000), 0.7)
    assert est.theta1 == 0.09
    assert est.theta1_dot == pytest.approx(-1.0)
    assert est.theta2 == 6.0
    assert est.theta2_dot == pytest.approx(100.0)
    est.update(sample(0.07, 20_000_000), None, 0.7)
    assert est.theta1_dot == pytest.approx(-2.0)
    assert est.theta2_dot == pytest.approx(100.0)
    assert (est.body_stamp_ns, est.wheel_stamp_ns) == (20_000_000, 10_000_000)


def test_the_driver_sample_object_may_be_reused() -> None:
    """Drivers update one Sample in place: the estimator copies the numbers, not the object."""
    ch = DifferenceChannel()
    ch.reset(0)
    s = sample(0.0, 0)
    ch.update(s)
    s.value, s.stamp_ns = 0.5, 10_000_000
    ch.update(s)
    assert ch.rate == pytest.approx(50.0)



def _feed(est: object, angles: np.ndarray, wheel: np.ndarray, period_ns: int = PERIOD_NS,
          u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run ``est`` over sampled angles; returns the θ̇1 and θ̇2 estimates of every step."""
    s1, s2 = Sample(), Sample()
    rates1, rates2 = np.empty(angles.size), np.empty(angles.size)
    est.reset(0)  # type: ignore[attr-defined]
    for k in range(angles.size):
        s1.value, s1.stamp_ns = float(angles[k]), (k + 1) * period_ns
        s2.value, s2.stamp_ns = float(wheel[k]), (k + 1) * period_ns
        est.update(s1, s2, 0.0 if u is None else float(u[k]))  # type: ignore[attr-defined]
        rates1[k], rates2[k] = est.theta1_dot, est.theta2_dot  # type: ignore[attr-defined]
    return rates1, rates2


def test_filtered_rate_is_the_difference_through_the_discrete_low_pass() -> None:
    # Independently: r_k = r_{k−1} + α (d_k − r_{k−1}), d_k = (x_k − x_{k−1}) / T, so at
    # z = e^{jωT} the gain from x is α (1 − z⁻¹) / (T (1 − (1 − α) z⁻¹)).
    cutoff, freq, dt = 20.0, 20.0, PERIOD_NS * 1e-9
    t = np.arange(4000) * dt
    x = np.sin(2 * np.pi * freq * t)
    rates, _ = _feed(FilteredEstimator(cutoff), x, np.zeros_like(x))
    alpha = 1 - math.exp(-2 * math.pi * cutoff * dt)
    z = np.exp(1j * 2 * np.pi * freq * dt)
    expected = abs(alpha * (1 - 1 / z) / (dt * (1 - (1 - alpha) / z)))
    amplitude = (rates[2000:].max() - rates[2000:].min()) / 2
    assert amplitude == pytest.approx(expected, rel=2e-3)
    # … which is close to the continuous low-pass of the derivative, 2π f / √2 at the cutoff.
    assert amplitude == pytest.approx(2 * np.pi * freq / math.sqrt(2), rel=0.02)


def test_filtered_rate_of_a_ramp_is_its_slope() -> None:
    t = np.arange(500) * PERIOD_NS * 1e-9
    r1, r2 = _feed(FilteredEstimator(10.0), 0.3 * t, -2.0 * t)
    assert r1[-1] == pytest.approx(0.3, rel=1e-9)
    assert r2[-1] == pytest.approx(-2.0, rel=1e-9)


def _riccati_fixed_point(a: np.ndarray, q: np.ndarray, h: np.ndarray,
                         r: np.ndarray) -> np.ndarray:
    """The filter's predicted covariance by iterating the Riccati recursion; returns L."""
    p = q.copy()
    for _ in range(100_000):
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
        nxt = a @ (p - gain @ h @ p) @ a.T + q
        if np.max(np.abs(nxt - p)) <= 1e-15 + 1e-12 * np.max(np.abs(p)):
            return nxt @ h.T @ np.linalg.inv(h @ nxt @ h.T + r)
        p = 0.5 * (nxt + nxt.T)
    raise AssertionError("no convergence")


def test_kalman_gain_is_the_fixed_point_of_the_filter_riccati_recursion() -> None:
    plant = PlantParams()
    design = kalman_design(plant, 0.01, 0.1, math.radians(0.05), 1e-3)
    # The DARE checked through its defining iteration, on the same A, H, R and the Q implied by
    # the returned covariance (which must then be a covariance and reproduce the gain).
    h = np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0]])
    r = np.diag([math.radians(0.05) ** 2, 1e-6])
    p = design.covariance
    q = p - design.a @ (p - design.gain @ h @ p) @ design.a.T
    assert np.all(np.linalg.eigvalsh(0.5 * (q + q.T)) > -1e-14)  # a covariance: PSD
    # That Q is the intended one: torques of 0.1 N m on the wheel (C2) and the body (C1), held
    # over the period, through eq (1) — discretised here by scipy's cont2discrete.
    from scipy.signal import cont2discrete

    inertia, i2 = plant.inertia, plant.i2
    a_gl = plant.ml * plant.g / inertia
    a_c = np.array([[0, 1, 0, 0], [a_gl, 0, 0, 0], [-a_gl, 0, 0, 0], [0, 0, 1, 0]], float)
    b_c = np.array([[0, 0], [-1 / inertia, 1 / inertia],
                    [(inertia + i2) / (inertia * i2), -1 / inertia], [0, 0]])
    _, b_d, *_ = cont2discrete((a_c, b_c, np.eye(4), np.zeros((4, 2))), 0.01, method="zoh")
    np.testing.assert_allclose(q, 0.01 * b_d @ b_d.T, rtol=1e-6, atol=1e-16)
    np.testing.assert_allclose(_riccati_fixed_point(design.a, q, h, r), design.gain, rtol=1e-6,
                               atol=1e-9)


def test_kalman_model_is_eq3_with_the_wheel_angle_appended() -> None:
    from gpcd.model import discrete_model

    plant = PlantParams()
    a_d, b_d, _ = discrete_model(plant, 0.01)
    design = kalman_design(plant, 0.01, 0.1, 1e-3, 1e-3)
    np.testing.assert_allclose(design.a[:3, :3], a_d, rtol=1e-12)
    np.testing.assert_allclose(design.b[:3], b_d, rtol=1e-12)
    # the whole 4-state model (θ2 appended, θ̇2 integrated into it) against scipy's ZOH of the
    # continuous model written out here
    from scipy.signal import cont2discrete

    inertia, i2 = plant.inertia, plant.i2
    a_gl = plant.ml * plant.g / inertia
    a_c = np.array([[0, 1, 0, 0], [a_gl, 0, 0, 0], [-a_gl, 0, 0, 0], [0, 0, 1, 0]], float)
    b_c = np.array([[0], [-1 / inertia], [(inertia + i2) / (inertia * i2)], [0]])
    a4, b4, *_ = cont2discrete((a_c, b_c, np.eye(4), np.zeros((4, 1))), 0.01, method="zoh")
    np.testing.assert_allclose(design.a, a4, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(design.b.reshape(4, -1)[:, :1], b4, rtol=1e-10, atol=1e-14)


def test_kalman_converges_to_the_state_of_a_noise_free_model_trajectory() -> None:
    plant = PlantParams()
    design = kalman_design(plant, 0.01, 0.1, math.radians(0.05), 1e-3)
    rng = np.random.default_rng(1)
    z = np.array([0.01, -0.05, 3.0, 0.0])
    n = 150  # 1.5 s: the open-loop trajectory grows as e^{8.24 t}, so errors are compared relative
    u = rng.normal(0.0, 0.05, n)
    angles, wheel, states = [], [], []
    for k in range(n):
        angles.append(z[0])
        wheel.append(z[3])
        states.append(z.copy())
        z = design.a @ z + design.b[:, 0] * u[k]
    est = KalmanEstimator(design)
    # The estimator predicts with u(k−1): shift the inputs by one step.
    r1, r2 = _feed(est, np.array(angles), np.array(wheel), 10_000_000,
                   np.concatenate([[0.0], u[:-1]]))
    truth = np.array(states)
    assert r1[-1] == pytest.approx(truth[-1, 1], rel=1e-8)
    assert r2[-1] == pytest.approx(truth[-1, 2], rel=1e-8)
    assert est.theta1 == pytest.approx(truth[-1, 0], rel=1e-8)
    # …and it did not start right: the first estimate of θ̇1 is 0, the truth −0.05.
    assert abs(r1[0] - truth[0, 1]) > 0.04


def test_make_estimator_builds_each_kind() -> None:
    plant = PlantParams()
    assert type(make_estimator(plant, 0.01, EstimatorConfig())) is DifferenceEstimator
    assert isinstance(make_estimator(plant, 0.01, EstimatorConfig(kind="filtered")),
                      FilteredEstimator)
    assert isinstance(make_estimator(plant, 0.01, EstimatorConfig(kind="kalman")),
                      KalmanEstimator)


@pytest.mark.parametrize("kind", ["difference", "filtered", "kalman"])
def test_estimator_update_allocates_nothing_that_stays(kind: str) -> None:
    est = make_estimator(PlantParams(), 0.01, EstimatorConfig(kind=kind))
    s1, s2 = Sample(), Sample()
    est.reset(0)

    def run(n: int, start: int) -> None:
        for k in range(start, start + n):
            s1.value, s1.stamp_ns = 1e-3 * math.sin(k), k * 10_000_000
            s2.value, s2.stamp_ns = 0.01 * k, k * 10_000_000
            est.update(s1 if k % 3 else None, s2, 0.01)

    run(1000, 1)
    before = sys.getallocatedblocks()
    run(20_000, 1001)
    assert sys.getallocatedblocks() - before < 20


def test_on_a_seeded_realistic_run_the_rate_error_orders_kalman_filtered_difference() -> None:
    errors = {}
    for kind in ("difference", "filtered", "kalman"):
        config = parse(f"estimator: {{kind: {kind}}}\n"
                       "sim: {initial_tilt_deg: 0, sensors: realistic, seed: 11}", "t")
        c = simulate.run(config, 6.0).columns
        assert simulate.run(config, 6.0).summary.fault is None
        rest = c["t"] >= 1.0
        errors[kind] = float(np.sqrt(np.mean((c["theta1_dot"] - c["theta1_dot_true"])[rest]**2)))
    assert errors["kalman"] < errors["filtered"] < errors["difference"]
