"""Generalized Predictive Control with a terminal-state penalty:
paper §3.1 eq (4), §3.2 eqs (5)–(13).

With N1 = 1 and Nu = Np = N (§3.2), the criterion minimised at each instant is (eq 13's reading,
DESIGN.md): ``J = Σ_{j=1..N} y(k+j)² + λ Σ_{j=0..N−1} Δu(k+j)² + x(k+N)ᵀ Q x(k+N)``. That is a
finite-horizon LQ problem, so the K of eq (13) is the first gain of the backward Riccati
recursion — computed here that way, because the literal form of eq (13) (powers Aʲ and the normal
equations) loses its digits once N·T is long against the unstable pole.

A control horizon Nu < N (the classic GPC knob the paper fixes at Nu = N) sets Δu(k+j) = 0 for
j ≥ Nu: the recursion then runs its last N − Nu stages with no input (P_j = CᵀC + AᵀP_{j+1}A)
and the Riccati step only over the first Nu.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpcd.errors import GpcdError
from gpcd.model import PlantModel, discrete_model

STATE_NAMES = ("theta1", "theta1_dot", "theta2_dot", "u_prev")


class UnstableGainError(GpcdError, ValueError):
    """The closed loop of a gain has spectral radius ≥ 1: it must never run (bad input, exit
    status 2: the values chose the gain)."""

    exit_status = 2


@dataclass(frozen=True)
class Gain:
    """K of eq (13) with what it was computed for; Δu = −K · [θ1, θ̇1, θ̇2, u(k−1)]."""

    K: tuple[float, float, float, float]
    period_s: float
    horizon: int
    lambda_: float
    spectral_radius: float
    control_horizon: int = 0
    """Nu, the moves the criterion optimises (0: Nu = ``horizon``, or infinite for the LQR)."""


def extended_model(a_d: np.ndarray, b_d: np.ndarray, c_d: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq (4): A_e = [[A_d, B_d], [0, 1]], B_e = [B_d; 1], C_e = [C_d, 0] for the input Δu."""
    n = a_d.shape[0]
    a_e = np.zeros((n + 1, n + 1))
    a_e[:n, :n] = a_d
    a_e[:n, n:] = b_d
    a_e[n, n] = 1.0
    b_e = np.vstack([b_d, [[1.0]]])
    c_e = np.hstack([c_d, [[0.0]]])
    return a_e, b_e, c_e


def terminal_matrix(weights: tuple[float, ...]) -> np.ndarray:
    """Q of eq (5) on x_e: 3 entries weigh the physical states (u(k−1) unweighted), 4 weigh all."""
    q = np.zeros((4, 4))
    q[np.arange(len(weights)), np.arange(len(weights))] = weights
    return q


def riccati_gains(a: np.ndarray, b: np.ndarray, c: np.ndarray, q: np.ndarray, lambda_: float,
                  horizon: int, control_horizon: int | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The time-varying optimal feedback of the criterion, Δu(k+j) = −K_j x(k+j) for j < Nu.

    P_N = Q + CᵀC (the last output and the terminal penalty); for j = N−1 … 1,
    P_j = CᵀC + AᵀP_{j+1}A when j ≥ Nu (no input there), else P_j = CᵀC + AᵀP_{j+1}(A − B K_j)
    with K_j = (λ + BᵀP_{j+1}B)⁻¹ BᵀP_{j+1}A. Returns the gains K_0 … K_{Nu−1} as an (Nu, n)
    array (K_0 is eq 13's) and h_j = λ + BᵀP_{j+1}B (Nu,): the criterion is
    ``x(k)ᵀP_0x(k) + Σ_j h_j (Δu(k+j) + K_j x(k+j))²`` for any Δu sequence (:mod:`gpcd.cgpc`).
    """
    nu = horizon if control_horizon is None else control_horizon
    if not 1 <= nu <= horizon:
        raise ValueError(f"control horizon {nu} outside 1 … {horizon}")
    ctc = c.T @ c
    p = q + ctc
    gains = np.zeros((nu, a.shape[0]))
    weights = np.zeros(nu)
    for j in range(horizon - 1, -1, -1):  # p is P_{j+1}
        if j >= nu:
            p = ctc + a.T @ p @ a
        else:
            h = lambda_ + b.T @ p @ b
            k = np.linalg.solve(h, b.T @ p @ a)
            gains[j], weights[j] = k[0], h.item()
            if j == 0:
                break
            p = ctc + a.T @ p @ (a - b @ k)
        p = 0.5 * (p + p.T)
    return gains, weights


def riccati_gain(a: np.ndarray, b: np.ndarray, c: np.ndarray, q: np.ndarray,
                 lambda_: float, horizon: int, control_horizon: int | None = None) -> np.ndarray:
    """The gain of eq (13), by the backward Riccati recursion of the same criterion
    (:func:`riccati_gains`' K_0), for Nu = ``control_horizon`` (default N). Returns (1, n)."""
    return riccati_gains(a, b, c, q, lambda_, horizon, control_horizon)[0][:1]


def spectral_radius(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> float:
    """max |eig(A − B K)|: the closed loop of Δu = −K x on the extended model."""
    return float(np.max(np.abs(np.linalg.eigvals(a - b @ k))))


def compute_gain(plant: PlantModel, period_s: float, horizon: int, lambda_: float,
                 terminal_weight: tuple[float, ...] = (1.0, 1.0, 1.0),
                 control_horizon: int | None = None) -> Gain:
    """K of eq (13) for the nominal plant, Nu = ``control_horizon`` (default N); refuses a gain
    whose closed loop is not stable."""
    a_e, b_e, c_e = extended_model(*discrete_model(plant, period_s))
    k = riccati_gain(a_e, b_e, c_e, terminal_matrix(terminal_weight), lambda_, horizon,
                     control_horizon)
    radius = spectral_radius(a_e, b_e, k)
    if not radius < 1.0:
        raise UnstableGainError(
            f"the gain at period {period_s:g} s, horizon {horizon} is not stabilising "
            f"(closed-loop spectral radius {radius:.6f} >= 1); lengthen the horizon or the period"
        )
    nu = horizon if control_horizon is None else control_horizon
    return Gain(tuple(float(v) for v in k[0]), period_s, horizon, lambda_, radius,  # type: ignore[arg-type]
                nu)
