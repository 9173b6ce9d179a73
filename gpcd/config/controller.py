"""``controller``: the law (GPC of eq 13 or the LQR baseline), its period, horizon and weights."""

from __future__ import annotations

from dataclasses import dataclass

from gpcd.configreader import Section
from gpcd.model import PlantModel

CONTROLLER_KINDS = ("gpc", "lqr")
MAX_HORIZON = 100_000
"""A horizon beyond this is a typo, not a design: the gain's recursion would take minutes."""
MAX_POLE_PERIOD = 5.0
"""The open-loop unstable pole √(m̄l g / I) [rad/s] times ``controller.period_s`` at most: the
body's divergence over one period (e^{pT}, 148 here; 1.09 on the paper's rig at T = 10 ms)."""


@dataclass(frozen=True)
class ControllerConfig:
    """§3.2: N1 = 1, Np = Nu = ``horizon``; λ; the terminal weight Q (3 or 4 diagonal entries).

    ``kind: gpc`` is the paper's law (eq 13); ``kind: lqr`` the infinite-horizon discrete LQR on
    the same extended model with stage weight CᵀC + diag(terminal_weight) and R = λ (``horizon``
    unused), the baseline of :mod:`gpcd.lqr`.
    """

    kind: str = "gpc"
    period_s: float = 0.01
    horizon: int = 40
    lambda_: float = 40.0
    terminal_weight: tuple[float, ...] = (1.0, 1.0, 1.0)


def read_controller(s: Section) -> ControllerConfig:
    """The ``controller`` section; the period against the plant is :func:`check_pole_period`'s."""
    d = ControllerConfig()
    return ControllerConfig(
        kind=s.choice("kind", d.kind, CONTROLLER_KINDS),
        period_s=s.number("period_s", d.period_s, minval=1e-5, maxval=1.0),
        horizon=s.integer("horizon", d.horizon, minval=1, maxval=MAX_HORIZON),
        lambda_=s.number("lambda", d.lambda_, minval=1e-6, maxval=1e9),
        terminal_weight=s.numbers("terminal_weight", d.terminal_weight, lengths=(3, 4), minval=0.0,
                                  maxval=1e9),
    )


def check_pole_period(s: Section, plant: PlantModel, period_s: float) -> None:
    """Refuse a period the body diverges over by more than e^:data:`MAX_POLE_PERIOD`: the
    discretised model and the gain's recursion would overflow (and no loop could hold it)."""
    pole = plant.unstable_pole
    if pole * period_s > MAX_POLE_PERIOD:
        raise s.error("period_s", f"{period_s:g} s is too long for the plant: its unstable pole "
                      f"is {pole:.4g} rad/s, pole x period must be <= {MAX_POLE_PERIOD:g}")
