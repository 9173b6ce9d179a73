"""gpcd.lqr against an independent computation: the Riccati recursion run to its fixed point."""

from __future__ import annotations

import numpy as np
import pytest

from gpcd.config import parse
from gpcd.gain import gain_for
from gpcd.gpc import UnstableGainError, extended_model
from gpcd.lqr import compute_lqr_gain, stage_weight
from gpcd.model import PlantParams, discrete_model


def _value_iteration(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """P ← Q + AᵀPA − AᵀPB(r + BᵀPB)⁻¹BᵀPA from P = Q until K stops moving; returns K."""
    p = q.copy()
    k_old = np.zeros((1, a.shape[0]))
    for _ in range(200_000):
        s = r + (b.T @ p @ b)[0, 0]
        k = (b.T @ p @ a) / s
        if np.max(np.abs(k - k_old) / np.abs(k)) <= 1e-13:
            return k
        p = q + a.T @ p @ a - s * (k.T @ k)
        p = 0.5 * (p + p.T)
        k_old = k
    raise AssertionError("value iteration did not converge")


def test_lqr_gain_is_the_fixed_point_of_the_riccati_recursion() -> None:
    plant = PlantParams()
    a, b, c = extended_model(*discrete_model(plant, 0.01))
    q = c.T @ c + np.diag([1.0, 1.0, 1.0, 0.0])
    expected = _value_iteration(a, b, q, 40.0)
    gain = compute_lqr_gain(plant, 0.01, 40.0, (1.0, 1.0, 1.0))
    np.testing.assert_allclose(gain.K, expected[0], rtol=1e-6)
    assert gain.horizon == 0
    assert gain.spectral_radius == pytest.approx(
        max(abs(np.linalg.eigvals(a - b @ np.array([gain.K])))), rel=1e-12)
    assert gain.spectral_radius < 1.0


def test_stage_weight_adds_the_terminal_diagonal_to_ctc() -> None:
    c = np.array([[1.0, 0.0, 0.0, 0.0]])
    q = stage_weight(c, (2.0, 3.0, 4.0, 5.0))
    np.testing.assert_array_equal(q, np.diag([3.0, 3.0, 4.0, 5.0]))


def test_without_a_wheel_speed_weight_the_lqr_is_refused() -> None:
    # θ̇2 is invisible to CᵀC: its mode stays on the unit circle, so no stabilising gain exists.
    with pytest.raises(UnstableGainError):
        compute_lqr_gain(PlantParams(), 0.01, 40.0, (1.0, 1.0, 0.0))


def test_design_picks_the_lqr_for_controller_kind_lqr() -> None:
    lqr = gain_for(parse("controller: {kind: lqr}", "t"))
    gpc = gain_for(parse("controller: {kind: gpc}", "t"))
    assert lqr.horizon == 0 and gpc.horizon == 40
    assert lqr.K != gpc.K
