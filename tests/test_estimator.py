"""gpcd.estimator, ``estimator.kind: difference`` (paper §5.1): backward differences of the
measured angles, checked against the arithmetic of the samples fed in."""

from __future__ import annotations

import pytest

from drivers.base import Sample
from gpcd.estimator import DifferenceChannel, DifferenceEstimator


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
