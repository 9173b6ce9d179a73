"""State estimation from the measured angles: paper §5.1 and two alternatives.

The estimator turns the newest samples (angle [rad], monotonic stamp [ns]) into the physical part
of the state x_e = [θ1, θ̇1, θ̇2, u(k−1)]. Pure and clock-free: time enters only through the stamps.
Three kinds (``estimator.kind``): ``difference``, the paper's numerical differentiation (§5.1);
``filtered``, the same differences through a first-order low-pass; ``kalman``, a steady-state
Kalman filter on the discrete model of eq (3), driven by the applied torque. All update in place
on plain floats, creating no containers per cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.linalg import solve_discrete_are

from drivers.base import Sample
from gpcd.config import EstimatorConfig
from gpcd.model import PlantModel, continuous_model, discretize


class DifferenceChannel:
    """One measured angle and its backward-difference rate.

    The rate is 0 until two samples exist, and held when no new sample came, so a slower sensor
    than the loop does not read as a standing-still one.
    """

    __slots__ = ("value", "rate", "stamp_ns", "count")

    def __init__(self) -> None:
        self.reset(0)

    def reset(self, now_ns: int) -> None:
        """Forget every sample; ``now_ns`` starts the silence clock of the sensor timeout."""
        self.value = 0.0
        self.rate = 0.0
        self.stamp_ns = now_ns
        self.count = 0

    def update(self, sample: Sample | None) -> None:
        """Take a new sample (None: nothing new, the last value and rate are held)."""
        if sample is None:
            return
        dt_ns = sample.stamp_ns - self.stamp_ns
        if self.count and dt_ns <= 0:
            return  # a stamp that does not advance carries no new information
        if self.count:
            self.rate = (sample.value - self.value) / (dt_ns * 1e-9)
        self.value = sample.value
        self.stamp_ns = sample.stamp_ns
        self.count += 1


class DifferenceEstimator:
    """``estimator.kind: difference`` — the paper's backward differences on both angles."""

    __slots__ = ("body", "wheel")

    def __init__(self) -> None:
        self.body = DifferenceChannel()
        self.wheel = DifferenceChannel()

    def reset(self, now_ns: int) -> None:
        self.body.reset(now_ns)
        self.wheel.reset(now_ns)

    def update(self, inclinometer: Sample | None, encoder: Sample | None, u_prev_nm: float) -> None:
        """Take this cycle's samples; ``u_prev_nm`` (unused here) is for model-based estimators."""
        self.body.update(inclinometer)
        self.wheel.update(encoder)

    @property
    def theta1(self) -> float:
        """θ1 [rad]."""
        return self.body.value

    @property
    def theta1_dot(self) -> float:
        """θ̇1 [rad/s]."""
        return self.body.rate

    @property
    def theta2(self) -> float:
        """θ2 [rad], the last wheel angle."""
        return self.wheel.value

    @property
    def theta2_dot(self) -> float:
        """θ̇2 [rad/s], the wheel relative to the body."""
        return self.wheel.rate

    @property
    def body_stamp_ns(self) -> int:
        return self.body.stamp_ns

    @property
    def wheel_stamp_ns(self) -> int:
        return self.wheel.stamp_ns


class FilteredChannel(DifferenceChannel):
    """A backward-difference rate through a first-order low-pass of cutoff ``cutoff_hz`` [Hz].

    The filter is discretised per sample with its actual interval dt (α = 1 − e^{−2π f_c dt}),
    so irregular sensor intervals keep the cutoff where it was configured. The first difference
    starts the filter, so it does not ramp up from zero.
    """

    __slots__ = ("omega",)

    def __init__(self, cutoff_hz: float) -> None:
        self.omega = 2.0 * math.pi * cutoff_hz
        super().__init__()

    def update(self, sample: Sample | None) -> None:
        if sample is None:
            return
        dt_ns = sample.stamp_ns - self.stamp_ns
        if self.count and dt_ns <= 0:
            return
        if self.count:
            dt = dt_ns * 1e-9
            raw = (sample.value - self.value) / dt
            if self.count == 1:
                self.rate = raw
            else:
                self.rate += (1.0 - math.exp(-self.omega * dt)) * (raw - self.rate)
        self.value = sample.value
        self.stamp_ns = sample.stamp_ns
        self.count += 1


class FilteredEstimator(DifferenceEstimator):
    """``estimator.kind: filtered`` — the paper's differences, each through a low-pass."""

    __slots__ = ()

    def __init__(self, cutoff_hz: float) -> None:
        self.body = FilteredChannel(cutoff_hz)
        self.wheel = FilteredChannel(cutoff_hz)


@dataclass(frozen=True)
class KalmanDesign:
    """The steady-state Kalman filter of :class:`KalmanEstimator` (arrays, built once).

    State z = [θ1, θ̇1, θ̇2, θ2]: eq (3)'s discrete model (ZOH at the control period) with the wheel
    angle appended, input u = C2 [N m], measurements y = [θ1, θ2]. ``a`` 4×4, ``b`` 4×1, ``gain`` L
    4×2 of the current-estimate form z ← z⁻ + L (y − H z⁻), ``covariance`` the predicted P⁻.
    """

    a: np.ndarray
    b: np.ndarray
    gain: np.ndarray
    covariance: np.ndarray


def kalman_design(plant: PlantModel, period_s: float, process_noise_nm: float,
                  inclinometer_noise_rad: float, encoder_noise_rad: float) -> KalmanDesign:
    """The filter for the nominal plant at ``period_s`` [s] (eqs 2–3 with θ2 appended).

    Process noise: torques of standard deviation ``process_noise_nm`` [N m], held over each period,
    both on the body (an unmodelled C1: pushes, friction) and on the wheel (the drive's torque
    error); measurement noise: the two standard deviations [rad]. The predicted covariance solves
    the filter's discrete algebraic Riccati equation (scipy, the dual of the control DARE).
    """
    a_c3, b_c3, _ = continuous_model(plant)
    a_c = np.zeros((4, 4))
    a_c[:3, :3] = a_c3
    a_c[3, 2] = 1.0  # θ2' = θ̇2
    inertia = plant.inertia
    # Inputs: the motor torque C2 (eq 2's B_c) and an external body torque C1 (eq 1's first row:
    # it accelerates the body by C1/I and, through θ̈2 = C2/i2 − θ̈1, the wheel by −C1/I).
    inputs = np.zeros((4, 2))
    inputs[:3, 0] = b_c3[:, 0]
    inputs[1, 1] = 1.0 / inertia
    inputs[2, 1] = -1.0 / inertia
    a_d, b_all = discretize(a_c, inputs, period_s)
    b_u, b_w = b_all[:, :1], b_all[:, 1:]
    q = process_noise_nm**2 * (b_w @ b_w.T + b_u @ b_u.T)
    r = np.diag([inclinometer_noise_rad**2, encoder_noise_rad**2])
    h = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    p = solve_discrete_are(a_d.T, h.T, q, r)
    gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    return KalmanDesign(a_d, b_u, gain, p)


class KalmanEstimator:
    """``estimator.kind: kalman`` — a steady-state Kalman filter driven by the applied torque.

    Each cycle predicts one control period ahead with u(k−1), then corrects with whichever
    samples are new. The gain is the steady state for both measurements every period; a channel
    without a new sample is simply not corrected (its column of L is skipped), which is what a
    slower sensor needs, if not the optimum. Plain floats per cycle: 4×4 by hand, no arrays.
    """

    __slots__ = ("a", "b", "l", "z0", "z1", "z2", "z3", "body_stamp_ns", "wheel_stamp_ns",
                 "body_seen", "wheel_seen")

    def __init__(self, design: KalmanDesign) -> None:
        self.a = tuple(tuple(float(v) for v in row) for row in design.a)
        self.b = tuple(float(v) for v in design.b[:, 0])
        self.l = tuple(tuple(float(v) for v in row) for row in design.gain)
        self.reset(0)

    def reset(self, now_ns: int) -> None:
        self.z0 = self.z1 = self.z2 = self.z3 = 0.0
        self.body_stamp_ns = self.wheel_stamp_ns = now_ns
        self.body_seen = self.wheel_seen = False

    def update(self, inclinometer: Sample | None, encoder: Sample | None, u_prev_nm: float) -> None:
        """Predict with ``u_prev_nm`` [N m] (the torque held over the last period), then correct."""
        # A stamp that does not advance is the same sample again, not a new measurement.
        if (inclinometer is not None and self.body_seen
                and inclinometer.stamp_ns <= self.body_stamp_ns):
            inclinometer = None
        if encoder is not None and self.wheel_seen and encoder.stamp_ns <= self.wheel_stamp_ns:
            encoder = None
        if not (self.body_seen and self.wheel_seen):
            # Until both sensors have spoken there is nothing to predict from: take the angles.
            if inclinometer is not None:
                self.z0, self.z1 = inclinometer.value, 0.0
                self.body_stamp_ns = inclinometer.stamp_ns
                self.body_seen = True
            if encoder is not None:
                self.z3, self.z2 = encoder.value, 0.0
                self.wheel_stamp_ns = encoder.stamp_ns
                self.wheel_seen = True
            return
        a, b, u = self.a, self.b, u_prev_nm
        z0, z1, z2, z3 = self.z0, self.z1, self.z2, self.z3
        a0, a1, a2, a3 = a
        p0 = a0[0] * z0 + a0[1] * z1 + a0[2] * z2 + a0[3] * z3 + b[0] * u
        p1 = a1[0] * z0 + a1[1] * z1 + a1[2] * z2 + a1[3] * z3 + b[1] * u
        p2 = a2[0] * z0 + a2[1] * z1 + a2[2] * z2 + a2[3] * z3 + b[2] * u
        p3 = a3[0] * z0 + a3[1] * z1 + a3[2] * z2 + a3[3] * z3 + b[3] * u
        e0 = e1 = 0.0
        if inclinometer is not None:
            e0 = inclinometer.value - p0
            self.body_stamp_ns = inclinometer.stamp_ns
        if encoder is not None:
            e1 = encoder.value - p3
            self.wheel_stamp_ns = encoder.stamp_ns
        l0, l1, l2, l3 = self.l
        self.z0 = p0 + l0[0] * e0 + l0[1] * e1
        self.z1 = p1 + l1[0] * e0 + l1[1] * e1
        self.z2 = p2 + l2[0] * e0 + l2[1] * e1
        self.z3 = p3 + l3[0] * e0 + l3[1] * e1

    @property
    def theta1(self) -> float:
        """θ1 [rad]."""
        return self.z0

    @property
    def theta1_dot(self) -> float:
        """θ̇1 [rad/s]."""
        return self.z1

    @property
    def theta2(self) -> float:
        """θ2 [rad]."""
        return self.z3

    @property
    def theta2_dot(self) -> float:
        """θ̇2 [rad/s]."""
        return self.z2


class Estimator(Protocol):
    """What :class:`gpcd.controller.ControllerStep` uses of an estimator."""

    def reset(self, now_ns: int) -> None: ...

    def update(self, inclinometer: Sample | None, encoder: Sample | None,
               u_prev_nm: float) -> None: ...

    @property
    def theta1(self) -> float: ...

    @property
    def theta1_dot(self) -> float: ...

    @property
    def theta2(self) -> float: ...

    @property
    def theta2_dot(self) -> float: ...

    @property
    def body_stamp_ns(self) -> int: ...

    @property
    def wheel_stamp_ns(self) -> int: ...


def make_estimator(plant: PlantModel, period_s: float, cfg: EstimatorConfig) -> Estimator:
    """The estimator ``cfg.kind`` for the nominal ``plant`` at the control period [s]."""
    if cfg.kind == "filtered":
        return FilteredEstimator(cfg.cutoff_hz)
    if cfg.kind == "kalman":
        return KalmanEstimator(kalman_design(plant, period_s, cfg.process_noise_nm,
                                             math.radians(cfg.inclinometer_noise_deg),
                                             cfg.encoder_noise_rad))
    return DifferenceEstimator()
