"""The controller step: measured angles → estimate → law (+ excitation) → clamp → safety verdict.

One step per control period, shared by ``gpcd simulate``, the daemon and the tests. It is pure
and clock-free (time enters through the sample stamps and ``now_ns``) and creates no containers:
the law Δu = −K·x_e (eq 13) is four multiplications on floats. ``controller.kind: cgpc`` gives the
step a :class:`gpcd.cgpc_law.ConstrainedLaw` instead, which solves a QP when a bound is active
(its solver binding allocates what it returns).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drivers.base import Sample
from gpcd.config import Config
from gpcd.config.controller import ConstraintsConfig
from gpcd.estimator import Estimator, make_estimator
from gpcd.excitation import Prbs
from gpcd.gpc import Gain
from gpcd.safety import RUNNING, Limits, Supervisor, check

if TYPE_CHECKING:
    from gpcd.cgpc_law import ConstrainedLaw


class ControllerStep:
    """Applies Δu(k) = −K x_e(k), u(k) = clamp(u(k−1) + Δu(k)) while the supervisor runs.

    After a step, ``theta1``, ``theta1_dot``, ``theta2_dot`` (the estimate) and ``u_nm`` (the
    command) describe the cycle; ``u_nm`` is also u(k−1) of the next step — the clamped value,
    or zero when not running, since that is what the wheel received. The supervisor engages only
    once the inclinometer has delivered an angle: before that θ1 reads 0 but is unknown.

    With an ``excitation`` its value is added to the law's command while running — before the
    clamp, so the sum is clamped and is the u(k−1) of the next step — and kept in
    ``excitation_nm`` (zero in every other state).

    With a ``law`` (cgpc) Δu(k) is the law's, not −K x_e; the clamp and the rest are the same.
    """

    __slots__ = ("k0", "k1", "k2", "k3", "torque_limit_nm", "estimator", "limits",
                 "supervisor", "theta1", "theta1_dot", "theta2_dot", "u_nm", "measured",
                 "excitation", "excitation_nm", "law")

    def __init__(self, gain: Gain, torque_limit_nm: float, estimator: Estimator,
                 limits: Limits, supervisor: Supervisor, excitation: Prbs | None = None,
                 law: ConstrainedLaw | None = None) -> None:
        self.k0, self.k1, self.k2, self.k3 = gain.K
        self.law = law
        self.torque_limit_nm = torque_limit_nm
        self.estimator = estimator
        self.limits = limits
        self.supervisor = supervisor
        self.theta1 = self.theta1_dot = self.theta2_dot = 0.0
        self.u_nm = 0.0
        self.measured = False
        self.excitation = excitation
        self.excitation_nm = 0.0

    def reset(self, now_ns: int) -> None:
        """Forget the estimator's history and the last command; sensors are timed from now."""
        self.estimator.reset(now_ns)
        self.u_nm = 0.0
        self.measured = False
        self.excitation_nm = 0.0
        if self.excitation is not None:
            self.excitation.reset()
        if self.law is not None:
            self.law.reset()

    @property
    def qp_fallbacks(self) -> int:
        """Cycles since start whose QP failed or hit its cap (0 without a constrained law)."""
        return 0 if self.law is None else self.law.fallbacks

    def step(self, inclinometer: Sample | None, encoder: Sample | None, now_ns: int) -> float:
        """One cycle at time ``now_ns``: returns the torque to command [N m]."""
        est = self.estimator
        est.update(inclinometer, encoder, self.u_nm)
        th1 = self.theta1 = est.theta1
        w1 = self.theta1_dot = est.theta1_dot
        w2 = self.theta2_dot = est.theta2_dot
        sup = self.supervisor
        reason = check(self.limits, th1, w1, w2, now_ns - est.body_stamp_ns,
                       now_ns - est.wheel_stamp_ns, sup.state == RUNNING)
        if reason is not None:
            sup.latch(reason)
        if inclinometer is not None:
            self.measured = True
        if self.measured:
            sup.engage_if(th1, self.limits)
        if sup.state == RUNNING:
            law = self.law
            if law is None:
                u = self.u_nm - (self.k0 * th1 + self.k1 * w1 + self.k2 * w2 + self.k3 * self.u_nm)
            else:
                u = self.u_nm + law.delta_u(th1, w1, w2, self.u_nm)
            if self.excitation is not None:
                e = self.excitation_nm = self.excitation.next()
                u += e
            limit = self.torque_limit_nm
            u = limit if u > limit else -limit if u < -limit else u
        else:
            u = 0.0
            self.excitation_nm = 0.0
        self.u_nm = u
        return u


def make_step(config: Config, gain: Gain, supervisor: Supervisor, *,
              realtime: bool = False) -> ControllerStep:
    """The controller step of ``config`` around ``gain``, with the estimator ``estimator.kind``
    designed for the nominal plant at the control period, ``controller.excitation`` when set,
    and for ``kind: cgpc`` its constrained law (condensed here, once) — ``realtime`` (the daemon,
    bench) also bounding each solve's time to ``constraints.max_solve_share`` of the period."""
    c = config.controller
    estimator = make_estimator(config.plant, c.period_s, config.estimator)
    excitation = None if c.excitation is None else Prbs(c.excitation, c.period_s)
    law = None
    if c.kind == "cgpc":
        from gpcd.cgpc import condense
        from gpcd.cgpc_law import ConstrainedLaw

        limits = c.constraints or ConstraintsConfig()
        qp = condense(config.plant, c.period_s, c.horizon, c.lambda_, c.terminal_weight, c.moves,
                      config.motor.torque_limit_nm, limits.wheel_speed_rad_s)
        time_limit_s = limits.max_solve_share * c.period_s if realtime else 0.0
        law = ConstrainedLaw(qp, limits.max_iterations, time_limit_s)
    return ControllerStep(gain, config.motor.torque_limit_nm, estimator,
                          Limits.from_config(config.safety), supervisor, excitation, law)
