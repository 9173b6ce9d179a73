"""The nonlinear plant of paper eq (1), integrated by fixed-step RK4.

Rows of eq (1) subtracted: ``I' θ̈1 = m̄l g sin θ1 + C1 − C2`` and ``θ̈2 = C2/i2 − θ̈1``, with
I' = I (1 + ΔI) — the inertia error of eq (14), applied to the plant only, never to the model the
gain is designed on. Pure Python floats: for a 4-state system they are several times faster than
numpy arrays, and the integrator keeps no state but floats (each stage's pair of accelerations is
a short-lived tuple, freed at once).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from gpcd.model import PlantModel

ExternalTorque = Callable[[float], float]
"""C1(t): the external torque on the body [N m] at plant time t [s]."""


class Plant:
    """State θ1, θ̇1 (body, rad, rad/s) and θ2, θ̇2 (wheel relative to the body).

    ``torque_limit_nm`` clamps the applied wheel torque C2 as the drive does; ``max_step_s`` bounds
    the RK4 sub-step, so any interval is integrated in ceil(dt / max_step_s) equal sub-steps.
    """

    def __init__(self, params: PlantModel, *, inertia_error: float = 0.0,
                 torque_limit_nm: float = math.inf, max_step_s: float = 1e-3,
                 external_torque: ExternalTorque | None = None) -> None:
        if max_step_s <= 0:
            raise ValueError("max_step_s must be > 0")
        self.params = params
        self.inertia = params.inertia * (1.0 + inertia_error)
        self.ml = params.ml
        self.ml_lateral = 0.0
        """m d sin φ [kg m] of masses off the body's axis (:mod:`sim.disturbances`): their gravity
        torque m g d sin(θ1 + φ) is ml's share in sin θ1 plus this one's in cos θ1."""
        self.i2 = params.i2
        self.g = params.g
        self.torque_limit_nm = torque_limit_nm
        self.max_step_s = max_step_s
        self.external_torque = external_torque
        self.t = 0.0
        self.theta1 = 0.0
        self.theta1_dot = 0.0
        self.theta2 = 0.0
        self.theta2_dot = 0.0
        self.torque_nm = 0.0

    def set_state(self, theta1: float = 0.0, theta1_dot: float = 0.0,
                  theta2: float = 0.0, theta2_dot: float = 0.0) -> None:
        self.theta1, self.theta1_dot = theta1, theta1_dot
        self.theta2, self.theta2_dot = theta2, theta2_dot

    def set_torque(self, torque_nm: float) -> None:
        """Hold the wheel torque C2 [N m] (clamped to the limit) until the next call: a ZOH."""
        limit = self.torque_limit_nm
        self.torque_nm = limit if torque_nm > limit else -limit if torque_nm < -limit else torque_nm

    def accelerations(self, t: float, theta1: float) -> tuple[float, float]:
        """(θ̈1, θ̈2) at time t [s] and body angle θ1 [rad] under the held torque: eq (1)."""
        c1 = self.external_torque(t) if self.external_torque is not None else 0.0
        c2 = self.torque_nm
        g = self.g
        acc1 = (self.ml * g * math.sin(theta1) + self.ml_lateral * g * math.cos(theta1)
                + c1 - c2) / self.inertia
        return acc1, c2 / self.i2 - acc1

    def advance(self, dt_s: float) -> None:
        """Integrate eq (1) over dt_s [s] by RK4 in equal sub-steps of at most max_step_s."""
        if dt_s <= 0.0:
            return
        n = max(1, math.ceil(dt_s / self.max_step_s - 1e-9))
        h = dt_s / n
        for _ in range(n):
            self._rk4(h)

    def _rk4(self, h: float) -> None:
        t, th1, w1, th2, w2 = self.t, self.theta1, self.theta1_dot, self.theta2, self.theta2_dot
        acc = self.accelerations
        a1, b1 = acc(t, th1)
        a2, b2 = acc(t + 0.5 * h, th1 + 0.5 * h * w1)
        a3, b3 = acc(t + 0.5 * h, th1 + 0.5 * h * (w1 + 0.5 * h * a1))
        a4, b4 = acc(t + h, th1 + h * (w1 + 0.5 * h * a2))
        # θ1 is driven by w1, whose stages are w1 + c·h·a_i; the wheel likewise (RK4 on a
        # second-order system written out so no state vector is built).
        self.theta1 = th1 + h * (w1 + h * (a1 + a2 + a3) / 6.0)
        self.theta1_dot = w1 + h * (a1 + 2.0 * a2 + 2.0 * a3 + a4) / 6.0
        self.theta2 = th2 + h * (w2 + h * (b1 + b2 + b3) / 6.0)
        self.theta2_dot = w2 + h * (b1 + 2.0 * b2 + 2.0 * b3 + b4) / 6.0
        self.t = t + h
