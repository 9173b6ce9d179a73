"""gpcd.gpc (paper §3.1 eq 4, §3.2 eqs 5–13) against independent evaluations of the same law.

The extended model is rebuilt here from ``scipy.signal.cont2discrete``; the gain is compared with
the literal eq (13) — G, L = [CA; …; CA^N] and C̄ of eqs (6)–(11) built here — where that is
well-conditioned, and with the sparse KKT system of the same LQ problem (states and Δu unknown,
the dynamics as equality constraints) at long horizons, where the literal form is shown to fail.
Criterion (DESIGN.md): Σ_{j=1..N} y(k+j)² + λ Σ Δu² + x(k+N)ᵀ Q x(k+N), N1 = 1, Np = Nu = N.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sparse
from scipy.signal import cont2discrete
from scipy.sparse.linalg import spsolve

from gpcd.gpc import (
    STATE_NAMES,
    UnstableGainError,
    compute_gain,
    extended_model,
    riccati_gain,
    spectral_radius,
    terminal_matrix,
)
from gpcd.model import PlantParams, continuous_model, discrete_model

PAPER_K = (-1.75067, -0.212547, -2.67989e-4, 0.253513)
PAPER_RADIUS = 0.940885


def extended(period_s: float, params: PlantParams | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq (4) built here from scipy's ZOH: A = [[A_d, B_d], [0, 1]], B = [B_d; 1], C = [1 0 0 0]."""
    a_c, b_c, c_c = continuous_model(params or PlantParams())
    a_d, b_d, *_ = cont2discrete((a_c, b_c, c_c, np.zeros((1, 1))), period_s, method="zoh")
    a = np.block([[a_d, b_d], [np.zeros((1, 3)), np.ones((1, 1))]])
    b = np.vstack([b_d, [[1.0]]])
    c = np.array([[1.0, 0.0, 0.0, 0.0]])
    return a, b, c


def diag_q(weights: tuple[float, ...]) -> np.ndarray:
    """Q on x_e: the given diagonal entries, zero beyond them (3 entries leave u(k−1) free)."""
    return np.diag(list(weights) + [0.0] * (4 - len(weights)))


def literal_eq_13(a: np.ndarray, b: np.ndarray, c: np.ndarray, q: np.ndarray, lam: float,
                  n: int) -> np.ndarray:
    """K = (GᵀG + λI + C̄ᵀQC̄)⁻¹ (GᵀL + C̄ᵀQAᴺ), first row: eqs (6)–(13) as printed."""
    powers = [np.eye(a.shape[0])]
    for _ in range(n):
        powers.append(powers[-1] @ a)
    g = np.zeros((n, n))
    for j in range(1, n + 1):  # row j−1: y(k+j) = Σ_i C A^{j−1−i} B Δu(k+i)
        for i in range(j):
            g[j - 1, i] = (c @ powers[j - 1 - i] @ b).item()
    big_l = np.vstack([c @ powers[j] for j in range(1, n + 1)])
    c_bar = np.hstack([powers[n - 1 - i] @ b for i in range(n)])
    lhs = g.T @ g + lam * np.eye(n) + c_bar.T @ q @ c_bar
    rhs = g.T @ big_l + c_bar.T @ q @ powers[n]
    return np.linalg.solve(lhs, rhs)[0]


def kkt_gain(a: np.ndarray, b: np.ndarray, c: np.ndarray, q: np.ndarray, lam: float,
             n: int) -> np.ndarray:
    """The same LQ problem as a sparse KKT system: unknowns x(k+1..k+N) and Δu(k..k+N−1),
    x(k+j+1) = A x(k+j) + B Δu(k+j) as equality constraints; K_i = −Δu(k) for x(k) = e_i."""
    nx = a.shape[0]
    n_states = nx * n
    n_vars = n_states + n
    ctc = c.T @ c
    hess = sparse.block_diag([sparse.csr_matrix(ctc)] * (n - 1) + [sparse.csr_matrix(ctc + q)]
                             + [sparse.identity(n) * lam], format="csr")
    eq = sparse.lil_matrix((n_states, n_vars))
    for j in range(n):
        rows = slice(j * nx, (j + 1) * nx)
        eq[rows, rows] = np.eye(nx)
        if j > 0:
            eq[rows, (j - 1) * nx:j * nx] = -a
        eq[rows, n_states + j] = -b
    kkt = sparse.bmat([[2.0 * hess, eq.T], [eq, None]], format="csc")
    k = np.zeros(nx)
    for i in range(nx):
        rhs = np.zeros(n_vars + n_states)
        rhs[n_vars:n_vars + nx] = a[:, i]  # x(k+1) − B Δu(k) = A e_i
        k[i] = -spsolve(kkt, rhs)[n_states]
    return k


def test_extended_model_is_eq_4() -> None:
    """A_e, B_e, C_e of the code equal eq (4) assembled here."""
    a_d, b_d, c_d = discrete_model(PlantParams(), 0.01)
    a_e, b_e, c_e = extended_model(a_d, b_d, c_d)
    a, b, c = extended(0.01)
    np.testing.assert_allclose(a_e, a, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b_e, b, rtol=1e-11, atol=1e-15)
    np.testing.assert_array_equal(c_e, c)


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0), (2.0, 0.0, 5.5), (1.0, 1.0, 1.0, 3.0)])
def test_terminal_matrix_is_the_diagonal(weights: tuple[float, ...]) -> None:
    """3 entries weigh θ1, θ̇1, θ̇2 and leave u(k−1) at 0; a 4th weighs u(k−1)."""
    np.testing.assert_array_equal(terminal_matrix(weights), diag_q(weights))


def test_paper_gain_at_10_ms() -> None:
    """DESIGN.md's check value (Tables 1–2, T = 10 ms) and its closed-loop spectral radius."""
    gain = compute_gain(PlantParams(), 0.01, 40, 40.0)
    np.testing.assert_allclose(gain.K, PAPER_K, rtol=5e-6)
    assert gain.spectral_radius == pytest.approx(PAPER_RADIUS, abs=2e-6)
    assert (gain.period_s, gain.horizon, gain.lambda_) == (0.01, 40, 40.0)
    assert STATE_NAMES == ("theta1", "theta1_dot", "theta2_dot", "u_prev")


def test_gain_equals_literal_eq_13_at_10_ms_n_40() -> None:
    """At the paper's setting the literal eq (13) is well-conditioned: agreement to ~1e-10."""
    a, b, c = extended(0.01)
    literal = literal_eq_13(a, b, c, diag_q((1.0, 1.0, 1.0)), 40.0, 40)
    np.testing.assert_allclose(compute_gain(PlantParams(), 0.01, 40, 40.0).K, literal,
                               rtol=1e-9, atol=0.0)


@pytest.mark.parametrize(("period_s", "horizon", "lam", "weights"), [
    (0.005, 60, 40.0, (1.0, 1.0, 1.0)),
    (0.02, 20, 40.0, (1.0, 1.0, 1.0)),
    (0.01, 100, 40.0, (1.0, 1.0, 1.0)),
    (0.002, 200, 40.0, (1.0, 1.0, 1.0)),
    (0.01, 40, 1.0, (1.0, 1.0, 1.0)),
    (0.01, 40, 400.0, (3.0, 0.5, 2.0)),
    (0.01, 40, 40.0, (1.0, 1.0, 1.0, 1.0)),
    (0.01, 60, 40.0, (1.0, 1.0, 1.0, 50.0)),
])
def test_gain_equals_literal_eq_13(period_s: float, horizon: int, lam: float,
                                   weights: tuple[float, ...]) -> None:
    """Other periods, horizons, weights where N·T ≤ 1 s keeps eq (13) well-conditioned."""
    a, b, c = extended(period_s)
    literal = literal_eq_13(a, b, c, diag_q(weights), lam, horizon)
    gain = compute_gain(PlantParams(), period_s, horizon, lam, weights)
    np.testing.assert_allclose(gain.K, literal, rtol=1e-7, atol=0.0)


def test_fourth_terminal_weight_changes_the_gain() -> None:
    """A 4-entry Q weighs u(k−1): the gain differs from the 3-entry one (eq 13 agrees above)."""
    three = np.array(compute_gain(PlantParams(), 0.01, 40, 40.0, (1.0, 1.0, 1.0)).K)
    four = np.array(compute_gain(PlantParams(), 0.01, 40, 40.0, (1.0, 1.0, 1.0, 1.0)).K)
    assert np.max(np.abs(four - three) / np.abs(three)) > 1e-3


@pytest.mark.parametrize(("period_s", "horizon"), [(0.001, 400), (0.01, 200), (0.01, 400)])
def test_gain_equals_kkt_at_long_horizons(period_s: float, horizon: int) -> None:
    """Against the sparse KKT system of the same LQ problem, where the literal form may fail."""
    a, b, c = extended(period_s)
    reference = kkt_gain(a, b, c, diag_q((1.0, 1.0, 1.0)), 40.0, horizon)
    np.testing.assert_allclose(compute_gain(PlantParams(), period_s, horizon, 40.0).K,
                               reference, rtol=1e-9, atol=0.0)


def test_kkt_reference_agrees_with_literal_where_both_are_sound() -> None:
    """The two references agree at the paper's setting, so neither is checked only by the code."""
    a, b, c = extended(0.01)
    q = diag_q((1.0, 1.0, 1.0, 2.0))
    np.testing.assert_allclose(kkt_gain(a, b, c, q, 40.0, 40), literal_eq_13(a, b, c, q, 40.0, 40),
                               rtol=1e-9)


@pytest.mark.parametrize(("horizon", "min_error"), [(200, 1e-3), (400, 0.5)])
def test_literal_eq_13_fails_at_long_horizons(horizon: int, min_error: float) -> None:
    """At T = 10 ms the literal form loses its digits: ≥ 0.1 % off at N = 200, meaningless at
    N = 400, while the code's gain still equals the KKT solution (test above)."""
    a, b, c = extended(0.01)
    q = diag_q((1.0, 1.0, 1.0))
    reference = kkt_gain(a, b, c, q, 40.0, horizon)
    literal = literal_eq_13(a, b, c, q, 40.0, horizon)
    assert np.max(np.abs(literal - reference) / np.abs(reference)) > min_error


def test_unstable_gain_is_refused_naming_period_and_horizon() -> None:
    """At T = 1 ms N = 40 (0.04 s horizon) the closed loop is unstable: refused, never returned."""
    a, b, c = extended(0.001)
    k = literal_eq_13(a, b, c, diag_q((1.0, 1.0, 1.0)), 40.0, 40)
    assert max(abs(np.roots(np.poly(a - b @ k[None, :])))) > 1.0
    with pytest.raises(UnstableGainError) as info:
        compute_gain(PlantParams(), 0.001, 40, 40.0)
    message = str(info.value)
    assert "0.001" in message and "40" in message


def _characteristic_polynomial(m: np.ndarray) -> np.ndarray:
    """Coefficients of det(zI − M) by the Faddeev–LeVerrier recursion (no eigen-solver)."""
    n = m.shape[0]
    coeffs = [1.0]
    mk = np.zeros_like(m)
    for k in range(1, n + 1):
        mk = m @ mk + coeffs[-1] * np.eye(n)
        coeffs.append(-np.trace(m @ mk) / k)
    return np.array(coeffs)


@pytest.mark.parametrize(("period_s", "horizon"), [(0.01, 40), (0.005, 60), (0.001, 400)])
def test_spectral_radius_against_characteristic_roots(period_s: float, horizon: int) -> None:
    """The reported radius equals the largest root of the closed loop's characteristic polynomial,
    the closed loop built here from the test's own A, B."""
    gain = compute_gain(PlantParams(), period_s, horizon, 40.0)
    a, b, _ = extended(period_s)
    closed = a - b @ np.array(gain.K)[None, :]
    radius = max(abs(np.roots(_characteristic_polynomial(closed))))
    assert gain.spectral_radius == pytest.approx(radius, abs=1e-6)
    assert gain.spectral_radius < 1.0
    assert spectral_radius(a, b, np.array(gain.K)[None, :]) == pytest.approx(radius, abs=1e-6)


def test_long_horizon_trends() -> None:
    """θ̇2 is unobservable from y: as N grows its gain tends to 0 and the radius to 1 (DESIGN.md)."""
    gains = [compute_gain(PlantParams(), 0.01, n, 40.0) for n in (40, 100, 400)]
    wheel = [abs(g.K[2]) for g in gains]
    radii = [g.spectral_radius for g in gains]
    assert wheel[0] > wheel[1] > wheel[2]
    assert wheel[2] < 0.05 * wheel[0]
    assert radii[0] < radii[1] < radii[2] < 1.0


def batch_gain(a: np.ndarray, b: np.ndarray, c: np.ndarray, q: np.ndarray, lam: float, n: int,
               nu: int) -> np.ndarray:
    """K for Nu moves (Δu(k+j) = 0 for j ≥ Nu) from the condensed criterion of eq (5) with the
    terminal weight, as one least-squares problem: the residual stacks y(k+1 … k+N) = L x + G ΔU,
    √λ ΔU and Q^½ x(k+N) = Q^½ (Aᴺ x + C̄ ΔU); K_i = −ΔU(k) for x = e_i."""
    nx = a.shape[0]
    powers = [np.eye(nx)]
    for _ in range(n):
        powers.append(powers[-1] @ a)
    g = np.zeros((n, nu))
    for j in range(1, n + 1):  # y(k+j) = C A^j x + Σ_{i<min(j,Nu)} C A^{j−1−i} B Δu(k+i)
        for i in range(min(j, nu)):
            g[j - 1, i] = (c @ powers[j - 1 - i] @ b).item()
    big_l = np.vstack([c @ powers[j] for j in range(1, n + 1)])
    c_bar = np.hstack([powers[n - 1 - i] @ b for i in range(nu)])
    q_half = np.sqrt(q)  # Q is diagonal here
    lhs = np.vstack([g, np.sqrt(lam) * np.eye(nu), q_half @ c_bar])
    k = np.zeros(nx)
    for i in range(nx):
        rhs = -np.concatenate([big_l[:, i], np.zeros(nu), q_half @ powers[n][:, i]])
        k[i] = -np.linalg.lstsq(lhs, rhs, rcond=None)[0][0]
    return k


@pytest.mark.parametrize(("horizon", "moves", "weights"), [
    (12, 1, (1.0, 1.0, 1.0)), (12, 3, (1.0, 1.0, 1.0)), (20, 5, (1.0, 1.0, 1.0)),
    (40, 1, (1.0, 1.0, 1.0)), (40, 10, (1.0, 1.0, 1.0)), (40, 39, (2.0, 0.5, 3.0, 1.0)),
    (30, 30, (1.0, 1.0, 1.0)),
])
def test_control_horizon_gain_equals_batch_least_squares(horizon: int, moves: int,
                                                         weights: tuple[float, ...]) -> None:
    """Nu < N: the recursion with no input over the last N − Nu stages equals the condensed
    least squares of the same criterion built here (T = 10 ms, where that is well-conditioned).
    Short horizons give gains that do not stabilise (refused by compute_gain): the recursion is
    compared there, the stable gain as well at N = 40 (Nu = 1 there does not stabilise either)."""
    a, b, c = extended(0.01)
    reference = batch_gain(a, b, c, diag_q(weights), 40.0, horizon, moves)
    a_e, b_e, c_e = extended_model(*discrete_model(PlantParams(), 0.01))
    k = riccati_gain(a_e, b_e, c_e, terminal_matrix(weights), 40.0, horizon, moves)[0]
    np.testing.assert_allclose(k, reference, rtol=1e-8, atol=0.0)
    if (horizon, moves) != (40, 1) and horizon >= 40:
        gain = compute_gain(PlantParams(), 0.01, horizon, 40.0, weights, control_horizon=moves)
        assert gain.K == tuple(k) and gain.control_horizon == moves


def test_control_horizon_changes_the_gain_and_n_reproduces_it() -> None:
    """Nu = N is today's gain (the paper's, bit for bit, and the batch reference's); Nu < N is
    another gain."""
    full = compute_gain(PlantParams(), 0.01, 40, 40.0, control_horizon=40)
    assert full.K == compute_gain(PlantParams(), 0.01, 40, 40.0).K
    np.testing.assert_allclose(full.K, PAPER_K, rtol=5e-6)
    a, b, c = extended(0.01)
    np.testing.assert_allclose(batch_gain(a, b, c, diag_q((1.0, 1.0, 1.0)), 40.0, 40, 40),
                               PAPER_K, rtol=5e-6)
    short = np.array(compute_gain(PlantParams(), 0.01, 40, 40.0, control_horizon=5).K)
    assert np.max(np.abs(short - np.array(PAPER_K)) / np.abs(np.array(PAPER_K))) > 1e-2


def test_control_horizon_outside_one_to_n_is_refused() -> None:
    """Nu must lie in 1 … N (the config bounds it the same way)."""
    for moves in (0, 41):
        with pytest.raises(ValueError, match="control horizon"):
            compute_gain(PlantParams(), 0.01, 40, 40.0, control_horizon=moves)
