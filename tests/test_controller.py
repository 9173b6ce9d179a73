"""gpcd.controller: one step — estimate → Δu = −K x_e → clamp → safety verdict — checked against
the arithmetic of the law done here with a hand-chosen K (DESIGN.md's state convention)."""

from __future__ import annotations

import math

import pytest

from drivers.base import Sample
from gpcd.controller import ControllerStep
from gpcd.estimator import DifferenceEstimator
from gpcd.gpc import Gain
from gpcd.safety import DISARMED, FAULT, IDLE, RUNNING, Limits, Supervisor

K = (-2.0, -0.5, 0.01, 0.25)
LIMIT_NM = 2.5
MS = 1_000_000
LIMITS = Limits(engage_tilt_rad=math.radians(20.0), max_tilt_rad=math.radians(35.0),
                max_wheel_speed_rad_s=1500.0, sensor_timeout_ns=50 * MS, max_overruns=10)


def sample(value: float, stamp_ns: int) -> Sample:
    s = Sample()
    s.value = value
    s.stamp_ns = stamp_ns
    return s


def make(k: tuple[float, float, float, float] = K, *, armed: bool = True,
         limit_nm: float = LIMIT_NM) -> ControllerStep:
    step = ControllerStep(Gain(k, 0.01, 40, 40.0, 0.9), limit_nm, DifferenceEstimator(),
                          LIMITS, Supervisor(armed=armed))
    step.reset(0)
    return step


def law(k: tuple[float, ...], x: tuple[float, float, float, float]) -> float:
    """u(k) = u(k−1) − K·x_e, unclamped."""
    return x[3] - sum(ki * xi for ki, xi in zip(k, x))


def test_law_on_the_estimated_state() -> None:
    """Two samples 10 ms apart: x_e = [θ1, Δθ1/T, Δθ2/T, u(k−1)] and u = u(k−1) − K x_e."""
    step = make()
    u0 = step.step(sample(0.10, 0), sample(0.0, 0), 0)
    assert step.supervisor.state == RUNNING
    assert u0 == pytest.approx(law(K, (0.10, 0.0, 0.0, 0.0)), rel=1e-12)
    u1 = step.step(sample(0.09, 10 * MS), sample(0.5, 10 * MS), 10 * MS)
    x1 = (0.09, -1.0, 50.0, u0)
    assert (step.theta1, step.theta1_dot, step.theta2_dot) == pytest.approx(x1[:3], rel=1e-12)
    assert u1 == pytest.approx(law(K, x1), rel=1e-12)
    assert step.u_nm == u1


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_clamp_and_clamped_u_prev(sign: float) -> None:
    """u is clamped to ±torque_limit, and the clamped value is u(k−1) of the next step."""
    k = (-100.0, 0.0, 0.0, 0.0)
    step = make(k)
    u0 = step.step(sample(sign * 0.1, 0), sample(0.0, 0), 0)
    assert u0 == sign * LIMIT_NM
    assert law(k, (sign * 0.1, 0.0, 0.0, 0.0)) == pytest.approx(sign * 10.0)
    u1 = step.step(sample(-sign * 0.02, 10 * MS), sample(0.0, 10 * MS), 10 * MS)
    # unclamped u(k−1) would give 10 − 2 = 8 (clamped again); the clamped one 2.5 − 2 = 0.5
    assert u1 == pytest.approx(sign * (LIMIT_NM - 2.0), rel=1e-12)


def test_zero_torque_when_not_running() -> None:
    """Disarmed: zero torque whatever the state, and u(k−1) stays 0."""
    step = make(armed=False)
    assert step.step(sample(0.1, 0), sample(0.0, 0), 0) == 0.0
    assert step.supervisor.state == DISARMED
    assert step.u_nm == 0.0


def test_engages_inside_the_window_only() -> None:
    """Armed at 25° (outside engage_tilt 20°): idle and zero until the body comes within it."""
    step = make()
    assert step.step(sample(math.radians(25.0), 0), sample(0.0, 0), 0) == 0.0
    assert step.supervisor.state == IDLE
    u = step.step(sample(math.radians(19.0), 10 * MS), sample(0.0, 10 * MS), 10 * MS)
    assert step.supervisor.state == RUNNING
    x = (math.radians(19.0), math.radians(-6.0) / 0.01, 0.0, 0.0)
    assert u == pytest.approx(max(-LIMIT_NM, min(LIMIT_NM, law(K, x))), rel=1e-12)


def test_does_not_engage_before_the_body_angle_is_measured() -> None:
    """No inclinometer sample yet: θ1 is unknown, not 0, so an armed step stays idle."""
    step = make()
    assert step.step(None, None, 1 * MS) == 0.0
    assert step.supervisor.state == IDLE
    assert step.step(sample(math.radians(30.0), 2 * MS), sample(0.0, 2 * MS), 2 * MS) == 0.0
    assert step.supervisor.state == IDLE


def test_zero_torque_in_the_cycle_the_fault_is_detected() -> None:
    """Running with a large command, then a tilt beyond max: that very step returns 0, latches
    the fault, and the torque stays 0 when the angle comes back."""
    step = make()
    assert step.step(sample(0.3, 0), sample(0.0, 0), 0) != 0.0
    assert step.step(sample(math.radians(36.0), 10 * MS), sample(0.0, 10 * MS), 10 * MS) == 0.0
    assert step.supervisor.state == FAULT
    assert "max_tilt_deg" in (step.supervisor.fault_reason or "")
    assert step.u_nm == 0.0
    assert step.step(sample(0.0, 20 * MS), sample(0.0, 20 * MS), 20 * MS) == 0.0
    assert step.supervisor.state == FAULT


def test_wheel_overspeed_faults() -> None:
    step = make()
    step.step(sample(0.0, 0), sample(0.0, 0), 0)
    assert step.step(sample(0.0, 10 * MS), sample(16.0, 10 * MS), 10 * MS) == 0.0
    assert "max_wheel_speed" in (step.supervisor.fault_reason or "")


def test_non_finite_sample_faults() -> None:
    step = make()
    step.step(sample(0.0, 0), sample(0.0, 0), 0)
    assert step.step(sample(math.nan, 10 * MS), sample(0.0, 10 * MS), 10 * MS) == 0.0
    assert "non-finite" in (step.supervisor.fault_reason or "")


def test_sensor_timeout_is_counted_from_start() -> None:
    """No sample at all: the silence is timed from reset, so 50 ms is fine and 50 ms + 1 ns
    is a fault (named for the inclinometer), with zero torque."""
    step = make()
    step.reset(1_000 * MS)
    assert step.step(None, None, 1_050 * MS) == 0.0
    assert step.supervisor.state != FAULT
    assert step.step(None, None, 1_050 * MS + 1) == 0.0
    assert step.supervisor.state == FAULT
    assert "inclinometer silent" in (step.supervisor.fault_reason or "")


def test_a_silent_encoder_faults_while_running() -> None:
    """The inclinometer keeps coming; the encoder stops after t = 0."""
    step = make()
    step.step(sample(0.0, 0), sample(0.0, 0), 0)
    for t in range(10, 60, 10):
        step.step(sample(0.0, t * MS), None, t * MS)
    assert step.supervisor.state == RUNNING
    assert step.step(sample(0.0, 60 * MS), None, 60 * MS) == 0.0
    assert "encoder silent" in (step.supervisor.fault_reason or "")


def test_reset_clears_u_prev() -> None:
    step = make()
    assert step.step(sample(0.1, 0), sample(0.0, 0), 0) != 0.0
    step.reset(10 * MS)
    assert step.u_nm == 0.0
