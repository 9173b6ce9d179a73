"""The baseline: an infinite-horizon discrete LQR on the extended model of eq (4).

Stage weight Q = CᵀC + diag(terminal_weight, 0) on x_e = [θ1, θ̇1, θ̇2, u(k−1)] and R = λ on Δu:
the GPC criterion of eq (13) with its terminal penalty spread over every step and the horizon taken
to infinity. The terminal weight is what weighs the wheel speed: with CᵀC alone θ̇2 is unobservable
from the cost and its (marginally stable) mode is left alone, so the wheel never settles.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from gpcd.gpc import Gain, UnstableGainError, extended_model, spectral_radius, terminal_matrix
from gpcd.model import PlantModel, discrete_model


def stage_weight(c_e: np.ndarray, terminal_weight: tuple[float, ...]) -> np.ndarray:
    """Q = CᵀC + diag(terminal_weight, 0…) (4×4) on the extended state."""
    return c_e.T @ c_e + terminal_matrix(terminal_weight)


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """K of the infinite-horizon discrete LQR (u = −K x) from the discrete algebraic Riccati
    equation P = AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q, solved by scipy. Returns K as (1, n)."""
    rr = np.array([[r]])
    p = solve_discrete_are(a, b, q, rr)
    return np.linalg.solve(rr + b.T @ p @ b, b.T @ p @ a)


def compute_lqr_gain(plant: PlantModel, period_s: float, lambda_: float,
                     terminal_weight: tuple[float, ...] = (1.0, 1.0, 1.0)) -> Gain:
    """The LQR gain for the nominal plant at ``period_s`` [s]; ``horizon`` 0 marks it infinite.

    Raises :class:`UnstableGainError` if the closed loop is not stable (a weight too small to
    detect the wheel-speed mode leaves it on the unit circle).
    """
    a_e, b_e, c_e = extended_model(*discrete_model(plant, period_s))
    try:
        k = dlqr(a_e, b_e, stage_weight(c_e, terminal_weight), lambda_)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise UnstableGainError(f"no LQR gain at period {period_s:g} s: {exc}") from None
    radius = spectral_radius(a_e, b_e, k)
    if not radius < 1.0 - 1e-9:
        raise UnstableGainError(
            f"the LQR gain at period {period_s:g} s is not stabilising (closed-loop spectral "
            f"radius {radius:.6f}); weigh the wheel speed (controller.terminal_weight[2] > 0)")
    return Gain(tuple(float(v) for v in k[0]), period_s, 0, lambda_, radius)  # type: ignore[arg-type]
