"""``controller``: the law (GPC of eq 13, its constrained form, or the LQR baseline), its period,
horizons and weights, and the constrained law's bounds."""

from __future__ import annotations

from dataclasses import dataclass

from gpcd.configreader import Section
from gpcd.model import PlantModel

CONTROLLER_KINDS = ("gpc", "cgpc", "lqr")
EXCITATION_KINDS = ("prbs",)
MAX_EXCITATION_SHARE = 0.2
"""``controller.excitation.amplitude_nm`` at most this share of the torque limit: the excitation
rides on the law's command and must leave it the rest to balance with."""
MAX_HORIZON = 100_000
"""A horizon beyond this is a typo, not a design: the gain's recursion would take minutes."""
MAX_QP_ITERATIONS = 10_000
"""``controller.constraints.max_iterations`` at most this: a cap is a bound on the cycle's work."""
MAX_POLE_PERIOD = 5.0
"""The open-loop unstable pole √(m̄l g / I) [rad/s] times ``controller.period_s`` at most: the
body's divergence over one period (e^{pT}, 148 here; 1.09 on the paper's rig at T = 10 ms)."""


@dataclass(frozen=True)
class ExcitationConfig:
    """``controller.excitation``: a pseudo-random binary torque ±``amplitude_nm`` [N m] added to
    the command while running, held ``period_s`` [s] (a whole number of control periods) per
    value, its sequence drawn from ``seed`` (:mod:`gpcd.excitation`); for ``gpcd identify``."""

    kind: str = "prbs"
    amplitude_nm: float = 0.0
    period_s: float = 0.01
    seed: int = 0


@dataclass(frozen=True)
class ConstraintsConfig:
    """``controller.constraints`` of ``kind: cgpc`` (:mod:`gpcd.cgpc`): the torque limit is always
    a hard bound on every predicted u(k+j); ``wheel_speed_rad_s`` [rad/s], when set, a soft bound on
    every predicted |θ̇2(k+j)|; ``max_iterations`` caps the QP solver's iterations per cycle (past
    it, that cycle applies the clamped unconstrained law, counted as a fallback), and in real time
    (the daemon, ``gpcd bench``) ``max_solve_share`` × ``controller.period_s`` caps its time the
    same way (an iteration costs ~15–25 µs at N = Nu = 100, so 1000 of them outlast a 10 ms
    period). ``gpcd simulate`` and sweeps apply the iteration cap only: their results do not depend
    on the machine's speed."""

    wheel_speed_rad_s: float | None = None
    max_iterations: int = 1000
    max_solve_share: float = 0.2


@dataclass(frozen=True)
class ControllerConfig:
    """§3.2: N1 = 1, Np = ``horizon``, Nu = :attr:`moves` (the paper's Nu = Np); λ; the terminal
    weight Q (3 or 4 diagonal entries).

    ``kind: gpc`` is the paper's law (eq 13); ``kind: cgpc`` minimises the same criterion each
    cycle as a QP under ``constraints`` (:mod:`gpcd.cgpc`); ``kind: lqr`` the infinite-horizon
    discrete LQR on the same extended model with stage weight CᵀC + diag(terminal_weight) and
    R = λ (``horizon`` unused), the baseline of :mod:`gpcd.lqr`. ``control_horizon`` is Nu
    (Δu = 0 after Nu moves; None: Nu = N); the LQR refuses it.
    """

    kind: str = "gpc"
    period_s: float = 0.01
    horizon: int = 40
    lambda_: float = 40.0
    terminal_weight: tuple[float, ...] = (1.0, 1.0, 1.0)
    excitation: ExcitationConfig | None = None
    """None: no excitation (the default)."""
    control_horizon: int | None = None
    """Nu, 1 … ``horizon``; None: Nu = N (the paper's)."""
    constraints: ConstraintsConfig | None = None
    """Set for ``kind: cgpc`` (its defaults when the section is absent), None for the others."""

    @property
    def moves(self) -> int:
        """Nu: ``control_horizon``, else ``horizon``."""
        return self.horizon if self.control_horizon is None else self.control_horizon


def _excitation(s: Section, control_period_s: float) -> ExcitationConfig:
    d = ExcitationConfig()
    value = ExcitationConfig(
        kind=s.choice("kind", d.kind, EXCITATION_KINDS),
        amplitude_nm=s.number("amplitude_nm", d.amplitude_nm, minval=0.0, maxval=1e3),
        period_s=s.number("period_s", control_period_s, minval=control_period_s, maxval=10.0),
        seed=s.integer("seed", d.seed, minval=0, maxval=(1 << 32) - 1),
    )
    s.finish()
    return value


def _constraints(s: Section) -> ConstraintsConfig:
    d = ConstraintsConfig()
    value = ConstraintsConfig(
        wheel_speed_rad_s=s.optional_number("wheel_speed_rad_s", above=0.0, maxval=1e5),
        max_iterations=s.integer("max_iterations", d.max_iterations, minval=1,
                                 maxval=MAX_QP_ITERATIONS),
        max_solve_share=s.number("max_solve_share", d.max_solve_share, minval=0.01, maxval=0.9),
    )
    s.finish()
    return value


def read_controller(s: Section) -> ControllerConfig:
    """The ``controller`` section; the period against the plant is :func:`check_pole_period`'s,
    the excitation against the torque limit :func:`check_excitation`'s."""
    d = ControllerConfig()
    kind = s.choice("kind", d.kind, CONTROLLER_KINDS)
    period_s = s.number("period_s", d.period_s, minval=1e-5, maxval=1.0)
    horizon = s.integer("horizon", d.horizon, minval=1, maxval=MAX_HORIZON)
    if kind == "lqr" and s.has("control_horizon"):
        raise s.error("control_horizon", "does not apply to kind lqr (its horizon is infinite)")
    if kind != "cgpc" and s.has("constraints"):
        raise s.error("constraints", f"apply to kind cgpc only, not {kind}")
    return ControllerConfig(
        kind=kind,
        period_s=period_s,
        horizon=horizon,
        control_horizon=s.optional_integer("control_horizon", minval=1, maxval=horizon),
        constraints=_constraints(s.section("constraints")) if kind == "cgpc" else None,
        lambda_=s.number("lambda", d.lambda_, minval=1e-6, maxval=1e9),
        terminal_weight=s.numbers("terminal_weight", d.terminal_weight, lengths=(3, 4), minval=0.0,
                                  maxval=1e9),
        excitation=_excitation(s.section("excitation"), period_s) if s.has("excitation")
        else None,
    )


def check_excitation(s: Section, controller: ControllerConfig, torque_limit_nm: float) -> None:
    """Refuse an excitation above :data:`MAX_EXCITATION_SHARE` of the torque limit [N m]."""
    e = controller.excitation
    if e is not None and e.amplitude_nm > MAX_EXCITATION_SHARE * torque_limit_nm:
        raise s.section("excitation").error(
            "amplitude_nm", f"{e.amplitude_nm:g} N m is more than "
            f"{MAX_EXCITATION_SHARE:.0%} of the torque limit ({torque_limit_nm:g} N m)")


def check_pole_period(s: Section, plant: PlantModel, period_s: float) -> None:
    """Refuse a period the body diverges over by more than e^:data:`MAX_POLE_PERIOD`: the
    discretised model and the gain's recursion would overflow (and no loop could hold it)."""
    pole = plant.unstable_pole
    if pole * period_s > MAX_POLE_PERIOD:
        raise s.error("period_s", f"{period_s:g} s is too long for the plant: its unstable pole "
                      f"is {pole:.4g} rad/s, pole x period must be <= {MAX_POLE_PERIOD:g}")
