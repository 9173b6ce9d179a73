"""State estimation from the measured angles: paper §5.1, velocities by numerical differentiation.

The estimator turns the newest samples (angle [rad], monotonic stamp [ns]) into the physical part
of the state x_e = [θ1, θ̇1, θ̇2, u(k−1)]. Pure and clock-free: time enters only through the stamps.
"""

from __future__ import annotations

from drivers.base import Sample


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
