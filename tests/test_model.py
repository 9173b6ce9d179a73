"""gpcd.model (paper §2.2–3.1, eqs 1–3) against independent computations.

The corrected eq (2) is checked against a finite-difference Jacobian of the nonlinear eq (1)
accelerations of ``sim.plant.Plant`` and against the mass matrix of eq (1) inverted here; the
zero-order hold against ``scipy.signal.cont2discrete`` and against its closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from gpcd.model import PlantParams, continuous_model, discrete_model, discretize
from sim.plant import Plant

TABLE_1 = {"m1": 3.30810, "m2": 3.33081, "l1": 0.06, "l2": 0.044, "i1": 0.0314683,
           "i2": 0.0004176}
PERIODS_S = (1e-4, 1e-3, 5e-3, 1e-2, 2e-2, 0.1)


def test_inertia_and_ml_follow_eq_1_from_table_1() -> None:
    """I = m1 l1² + m2 l2² + i1 and m̄l = m1 l1 + m2 l2, with Table 1's numbers typed in here."""
    p = PlantParams()
    assert p.inertia == pytest.approx(3.30810 * 0.06**2 + 3.33081 * 0.044**2 + 0.0314683,
                                      rel=1e-15)
    assert p.ml == pytest.approx(3.30810 * 0.06 + 3.33081 * 0.044, rel=1e-15)
    assert p.inertia == pytest.approx(0.0498259, abs=1e-7)


def test_unstable_pole_is_the_positive_eigenvalue_of_a_c() -> None:
    """√(m̄l g / I) ≈ 8.24 rad/s (DESIGN.md) is the one eigenvalue of A_c in the right half plane."""
    p = PlantParams()
    eig = np.linalg.eigvals(continuous_model(p)[0])
    assert max(eig.real) == pytest.approx(p.unstable_pole, rel=1e-12)
    assert p.unstable_pole == pytest.approx(8.24, abs=0.005)


def _mass_matrix_model(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """A_c, B_c of x = [θ1, θ̇1, θ̇2] from eq (1) as printed: q̈ = M⁻¹ ([m̄l g θ1 + C1, C2]),
    linearised (sin θ1 ≈ θ1), by solving with the mass matrix rather than subtracting rows."""
    m = np.array([[p.inertia + p.i2, p.i2], [p.i2, p.i2]])
    d_theta1 = np.linalg.solve(m, [p.ml * p.g, 0.0])  # ∂q̈/∂θ1
    d_c2 = np.linalg.solve(m, [0.0, 1.0])  # ∂q̈/∂C2
    a = np.array([[0.0, 1.0, 0.0], [d_theta1[0], 0.0, 0.0], [d_theta1[1], 0.0, 0.0]])
    b = np.array([[0.0], [d_c2[0]], [d_c2[1]]])
    return a, b


def _jacobian_of_plant(p: PlantParams, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of Plant.accelerations (eq 1 nonlinear) about the upright, u = 0."""
    plant = Plant(p)

    def acc(theta1: float, torque: float) -> np.ndarray:
        plant.set_torque(torque)
        return np.array(plant.accelerations(0.0, theta1))

    d_theta1 = (acc(h, 0.0) - acc(-h, 0.0)) / (2 * h)
    d_c2 = (acc(0.0, h) - acc(0.0, -h)) / (2 * h)
    a = np.array([[0.0, 1.0, 0.0], [d_theta1[0], 0.0, 0.0], [d_theta1[1], 0.0, 0.0]])
    b = np.array([[0.0], [d_c2[0]], [d_c2[1]]])
    return a, b


@pytest.mark.parametrize("params", [PlantParams(), PlantParams(m1=1.0, l2=0.1, i2=0.01, g=3.7)])
def test_eq_2_corrected_is_the_jacobian_of_eq_1(params: PlantParams) -> None:
    """The corrected A_c, B_c equal both the finite-difference Jacobian of the plant's eq (1)
    and the linearisation of eq (1) through its mass matrix."""
    a_c, b_c, c_c = continuous_model(params)
    a_fd, b_fd = _jacobian_of_plant(params)
    a_m, b_m = _mass_matrix_model(params)
    np.testing.assert_allclose(a_c, a_m, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b_c, b_m, rtol=1e-10, atol=0.0)
    np.testing.assert_allclose(a_c, a_fd, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(b_c, b_fd, rtol=1e-7, atol=0.0)
    np.testing.assert_array_equal(c_c, [[1.0, 0.0, 0.0]])


def test_errata_of_eq_2() -> None:
    """DESIGN.md's errata, entry by entry: row 3 of A_c is θ̈2 (= −m̄l g/I per θ1);
    B_c = [0, −1/I, (I + i2)/(I i2)] — not the printed (i2 + I)/I — and a positive wheel torque
    pushes the body towards negative θ1."""
    p = PlantParams()
    inertia = TABLE_1["m1"] * TABLE_1["l1"] ** 2 + TABLE_1["m2"] * TABLE_1["l2"] ** 2 \
        + TABLE_1["i1"]
    a_c, b_c, _ = continuous_model(p)
    assert a_c[2, 0] == pytest.approx(-p.ml * p.g / inertia, rel=1e-12)
    assert b_c[1, 0] == pytest.approx(-1.0 / inertia, rel=1e-12)
    assert b_c[1, 0] < 0.0
    assert b_c[2, 0] == pytest.approx((inertia + TABLE_1["i2"]) / (inertia * TABLE_1["i2"]),
                                      rel=1e-12)
    assert b_c[2, 0] != pytest.approx((inertia + TABLE_1["i2"]) / inertia, rel=1e-3)


@pytest.mark.parametrize("period_s", PERIODS_S)
def test_discretize_equals_scipy_zoh(period_s: float) -> None:
    """Eq (3) against ``scipy.signal.cont2discrete(method="zoh")``."""
    a_c, b_c, c_c = continuous_model(PlantParams())
    a_d, b_d = discretize(a_c, b_c, period_s)
    a_ref, b_ref, *_ = cont2discrete((a_c, b_c, c_c, np.zeros((1, 1))), period_s, method="zoh")
    np.testing.assert_allclose(a_d, a_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(b_d, b_ref, rtol=1e-11, atol=1e-16)


@pytest.mark.parametrize("period_s", PERIODS_S)
def test_discrete_model_equals_closed_form(period_s: float) -> None:
    """Eq (3) against its closed form: θ1 is a cosh/sinh pair at ω = √(m̄l g/I), and θ̇2 is
    θ̇2(0) − ω² ∫θ1 + b3 T u, integrated by hand."""
    p = PlantParams()
    w, t = p.unstable_pole, period_s
    ch, sh = math.cosh(w * t), math.sinh(w * t)
    b1 = -1.0 / p.inertia
    b3 = (p.inertia + p.i2) / (p.inertia * p.i2)
    a_ref = np.array([[ch, sh / w, 0.0], [w * sh, ch, 0.0], [-w * sh, -(ch - 1.0), 1.0]])
    b_ref = np.array([[b1 * (ch - 1.0) / w**2], [b1 * sh / w], [b3 * t - b1 * (sh / w - t)]])
    a_d, b_d, c_d = discrete_model(p, period_s)
    np.testing.assert_allclose(a_d, a_ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(b_d, b_ref, rtol=1e-8, atol=1e-15)
    np.testing.assert_array_equal(c_d, [[1.0, 0.0, 0.0]])
