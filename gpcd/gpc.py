"""Generalized Predictive Control with a terminal-state penalty:
paper §3.1 eq (4), §3.2 eqs (5)–(13).

With N1 = 1 and Nu = Np = N (§3.2), the criterion minimised at each instant is (eq 13's reading,
DESIGN.md): ``J = Σ_{j=1..N} y(k+j)² + λ Σ_{j=0..N−1} Δu(k+j)² + x(k+N)ᵀ Q x(k+N)``. That is a
finite-horizon LQ problem, so the K of eq (13) is the first gain of the backward Riccati
recursion — computed here that way, because the literal form of eq (13) (powers Aʲ and the normal
equations) loses its digits once N·T is long against the unstable pole.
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


def riccati_gain(a: np.ndarray, b: np.ndarray, c: np.ndarray, q: np.ndarray,
                 lambda_: float, horizon: int) -> np.ndarray:
    """The gain of eq (13), by the backward Riccati recursion of the same criterion.

    P_N = Q + CᵀC (the last output and the terminal penalty); P_j = CᵀC + AᵀP_{j+1}(A − B K_j)
    for j = N−1 … 1; K = (λ + BᵀP_1B)⁻¹ BᵀP_1A. Returns K as a (1, n) array.
    """
    ctc = c.T @ c
    p = q + ctc
    for _ in range(horizon - 1):
        k = np.linalg.solve(lambda_ + b.T @ p @ b, b.T @ p @ a)
        p = ctc + a.T @ p @ (a - b @ k)
        p = 0.5 * (p + p.T)
    return np.linalg.solve(lambda_ + b.T @ p @ b, b.T @ p @ a)


def spectral_radius(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> float:
    """max |eig(A − B K)|: the closed loop of Δu = −K x on the extended model."""
    return float(np.max(np.abs(np.linalg.eigvals(a - b @ k))))


def compute_gain(plant: PlantModel, period_s: float, horizon: int, lambda_: float,
                 terminal_weight: tuple[float, ...] = (1.0, 1.0, 1.0)) -> Gain:
    """K of eq (13) for the nominal plant; refuses a gain whose closed loop is not stable."""
    a_e, b_e, c_e = extended_model(*discrete_model(plant, period_s))
    k = riccati_gain(a_e, b_e, c_e, terminal_matrix(terminal_weight), lambda_, horizon)
    radius = spectral_radius(a_e, b_e, k)
    if not radius < 1.0:
        raise UnstableGainError(
            f"the gain at period {period_s:g} s, horizon {horizon} is not stabilising "
            f"(closed-loop spectral radius {radius:.6f} >= 1); lengthen the horizon or the period"
        )
    return Gain(tuple(float(v) for v in k[0]), period_s, horizon, lambda_, radius)  # type: ignore[arg-type]
