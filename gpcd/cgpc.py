"""The constrained GPC: the paper's criterion (eq 5 with the terminal weight) minimised each cycle
as a quadratic programme under the torque limit and a soft wheel-speed bound.

The criterion J = Σ_{j=1..N} y(k+j)² + λ Σ_{j<Nu} Δu(k+j)² + x(k+N)ᵀ Q x(k+N) over the extended
model of eq (4), with Δu(k+j) = 0 for j ≥ Nu. Condensed in the plain moves Δu its Hessian carries
the open-loop pole (cond ~1e7 at N = 100, T = 10 ms: :func:`plain_hessian`). Here the moves are
written around the finite-horizon optimal feedback of :func:`gpcd.gpc.riccati_gains`,
Δu(k+j) = −K_j x(k+j) + v_j, so that J = x(k)ᵀP_0x(k) + Σ_j h_j v_j² exactly: the Hessian in v is
diagonal and constant, the linear term is zero, and with z_j = √(2h_j) v_j it is the identity.
v = 0 is the unconstrained optimum, Δu(k) = −K_0 x(k), the gpc command of eq (13).

Constraints, all affine in z with a constant matrix and bounds that move with x(k):

- hard, |u(k+j)| ≤ τmax for j = 0 … Nu−1 (u is constant after Nu, so that is every j);
- soft, |θ̇2(k+j)| ≤ ω + s for j = 1 … N, with one slack s ≥ 0 costing
  :data:`SLACK_QUADRATIC` s² + :data:`SLACK_LINEAR` s (an exact penalty: s = 0 whenever the bound
  can hold), so the programme is always feasible.

This module is pure numerics (numpy); :mod:`gpcd.cgpc_law` runs it in the control step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpcd.gpc import extended_model, riccati_gains, terminal_matrix
from gpcd.model import PlantModel, discrete_model

SLACK_QUADRATIC = 1e4
"""Weight of s² [1/(rad/s)²] for the wheel-speed slack s [rad/s]: against the terminal weight on
θ̇2 (1 by default) a violation costs 10⁴ times more than the speed it exceeds by."""
SLACK_LINEAR = 1e4
"""Weight of s [1/(rad/s)]: the linear part makes the penalty exact (no violation while the bound
can be met, whatever the multiplier stays below it)."""
INF = 1e30
"""A bound that never binds (DAQP's infinity)."""


@dataclass(frozen=True)
class CondensedQp:
    """The condensed programme minimise ½ zᵀHz + fᵀz s.t. lower − F x ≤ M z ≤ upper − F x.

    ``gains`` (Nu, 4) and ``weights`` h (Nu,) are the feedback the moves are written around;
    ``scale`` (n,) maps z to the physical variables (v_j = scale_j z_j [N m], s = scale_s z_s
    [rad/s]). Rows: ``torque_rows`` u(k+j), j = 0 … Nu−1; then, with a wheel bound, 2N rows
    θ̇2(k+j) ∓ s, j = 1 … N (upper then lower side); then s ≥ 0. ``predict_u`` (N, 4) and
    ``predict_u_z`` (N, n) give u(k+j) = predict_u x + predict_u_z z, j = 0 … N−1, and
    ``predict_w``, ``predict_w_z`` θ̇2(k+j), j = 1 … N, for checks of a plan.
    """

    hessian: np.ndarray
    linear: np.ndarray
    matrix: np.ndarray
    offset: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    gains: np.ndarray
    weights: np.ndarray
    scale: np.ndarray
    torque_rows: int
    predict_u: np.ndarray
    predict_u_z: np.ndarray
    predict_w: np.ndarray
    predict_w_z: np.ndarray

    @property
    def moves(self) -> int:
        """Nu."""
        return self.torque_rows

    @property
    def has_slack(self) -> bool:
        return self.hessian.shape[0] > self.torque_rows


def _predictions(a: np.ndarray, b: np.ndarray, gains: np.ndarray, horizon: int
                 ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """x(k+j) = Φ_j x(k) + Γ_j v for j = 0 … N under Δu(k+j) = −K_j x(k+j) + v_j (j < Nu),
    0 after."""
    nx, nu = a.shape[0], gains.shape[0]
    phi, gam = np.eye(nx), np.zeros((nx, nu))
    phis, gams = [phi], [gam]
    for j in range(horizon):
        if j < nu:
            closed = a - b @ gains[j:j + 1]
            phi, gam = closed @ phi, closed @ gam
            gam[:, j] += b[:, 0]
        else:
            phi, gam = a @ phi, a @ gam
        phis.append(phi)
        gams.append(gam)
    return phis, gams


def condense(plant: PlantModel, period_s: float, horizon: int, lambda_: float,
             terminal_weight: tuple[float, ...], control_horizon: int, torque_limit_nm: float,
             wheel_speed_rad_s: float | None) -> CondensedQp:
    """The programme of this module's criterion for the nominal plant at ``period_s`` [s]."""
    a, b, c = extended_model(*discrete_model(plant, period_s))
    gains, weights = riccati_gains(a, b, c, terminal_matrix(terminal_weight), lambda_, horizon,
                                   control_horizon)
    nu = control_horizon
    phis, gams = _predictions(a, b, gains, horizon)
    slack = wheel_speed_rad_s is not None
    n = nu + (1 if slack else 0)
    scale = np.empty(n)
    scale[:nu] = 1.0 / np.sqrt(2.0 * weights)
    if slack:
        scale[nu] = 1.0 / np.sqrt(2.0 * SLACK_QUADRATIC)

    def in_z(row: np.ndarray) -> np.ndarray:  # a row in v (Nu,) as a row in z (n,)
        out = np.zeros(n)
        out[:nu] = row * scale[:nu]
        return out

    # u(k+j) is the 4th extended state of x(k+j+1); θ̇2(k+j) the 3rd of x(k+j)
    pu = np.array([phis[j + 1][3] for j in range(horizon)])
    pu_z = np.array([in_z(gams[j + 1][3]) for j in range(horizon)])
    pw = np.array([phis[j][2] for j in range(1, horizon + 1)])
    pw_z = np.array([in_z(gams[j][2]) for j in range(1, horizon + 1)])
    rows, offsets = [pu_z[:nu]], [pu[:nu]]
    upper, lower = [np.full(nu, torque_limit_nm)], [np.full(nu, -torque_limit_nm)]
    linear = np.zeros(n)
    if slack:
        assert wheel_speed_rad_s is not None
        up, down = pw_z.copy(), pw_z.copy()
        up[:, nu] = -scale[nu]  # θ̇2 − s ≤ ω
        down[:, nu] = scale[nu]  # θ̇2 + s ≥ −ω
        last = np.zeros((1, n))
        last[0, nu] = 1.0  # s ≥ 0
        rows += [up, down, last]
        offsets += [pw, pw, np.zeros((1, 4))]
        upper += [np.full(horizon, wheel_speed_rad_s), np.full(horizon, INF), np.full(1, INF)]
        lower += [np.full(horizon, -INF), np.full(horizon, -wheel_speed_rad_s), np.zeros(1)]
        linear[nu] = SLACK_LINEAR * scale[nu]
    return CondensedQp(
        hessian=np.eye(n), linear=linear, matrix=np.ascontiguousarray(np.vstack(rows)),
        offset=np.ascontiguousarray(np.vstack(offsets)), upper=np.concatenate(upper),
        lower=np.concatenate(lower), gains=gains, weights=weights, scale=scale, torque_rows=nu,
        predict_u=pu, predict_u_z=pu_z, predict_w=pw, predict_w_z=pw_z)


def plain_hessian(plant: PlantModel, period_s: float, horizon: int, lambda_: float,
                  terminal_weight: tuple[float, ...], control_horizon: int) -> np.ndarray:
    """The Hessian of the same criterion condensed in the plain moves Δu (Nu × Nu): what the
    pre-stabilised form avoids (its condition number is the figure to compare)."""
    a, b, c = extended_model(*discrete_model(plant, period_s))
    q = terminal_matrix(terminal_weight)
    nx = a.shape[0]
    gam = np.zeros((nx, control_horizon))
    hess = lambda_ * np.eye(control_horizon)
    for j in range(horizon):  # x(k+j+1) = A x(k+j) + B Δu(k+j)
        gam = a @ gam
        if j < control_horizon:
            gam[:, j] += b[:, 0]
        y = c @ gam
        hess += y.T @ y
    hess += gam.T @ q @ gam
    return 2.0 * hess
