"""sim.plant: fixed-step RK4 of eq (1) against ``scipy.integrate.solve_ivp`` (tight rtol) of eq (1)
written here with the full mass matrix M = [[I' + i2, i2], [i2, i2]], I' = I (1 + ΔI) (eq 14)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gpcd.model import PlantParams
from sim.plant import Plant

P = PlantParams()
X0 = (0.2, 0.1, 1.0, -3.0)


def reference(duration_s: float, x0: tuple[float, float, float, float], torque_nm: float, *,
              inertia_error: float = 0.0,
              c1: Callable[[float], float] = lambda t: 0.0) -> np.ndarray:
    """[θ1, θ̇1, θ2, θ̇2] after ``duration_s`` by solve_ivp of M q̈ = [C1 + m̄l g sin θ1, C2]."""
    inertia = (P.m1 * P.l1**2 + P.m2 * P.l2**2 + P.i1) * (1.0 + inertia_error)
    ml = P.m1 * P.l1 + P.m2 * P.l2
    mass = np.array([[inertia + P.i2, P.i2], [P.i2, P.i2]])

    def rhs(t: float, x: np.ndarray) -> list[float]:
        acc = np.linalg.solve(mass, [c1(t) + ml * P.g * math.sin(x[0]), torque_nm])
        return [x[1], acc[0], x[3], acc[1]]

    sol = solve_ivp(rhs, (0.0, duration_s), list(x0), method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success
    return np.asarray(sol.y[:, -1])


def simulate(duration_s: float, x0: tuple[float, float, float, float], torque_nm: float, *,
             periods: int = 50, **kwargs: object) -> np.ndarray:
    """The plant under test, advanced period by period with a held torque."""
    plant = Plant(P, **kwargs)  # type: ignore[arg-type]
    plant.set_state(*x0)
    plant.set_torque(torque_nm)
    for _ in range(periods):
        plant.advance(duration_s / periods)
    assert plant.t == pytest.approx(duration_s, rel=1e-12)
    return np.array([plant.theta1, plant.theta1_dot, plant.theta2, plant.theta2_dot])


@pytest.mark.parametrize("max_step_s", [1e-4, 1e-3])
def test_free_motion_against_solve_ivp(max_step_s: float) -> None:
    """Torque held at 0.3 N m, from a tilt with velocities; RK4 error O(h⁴) at either sub-step."""
    got = simulate(0.5, X0, 0.3, max_step_s=max_step_s)
    rtol = 1e-9 if max_step_s == 1e-4 else 1e-7
    np.testing.assert_allclose(got, reference(0.5, X0, 0.3), rtol=rtol, atol=rtol)


@pytest.mark.parametrize("inertia_error", [0.10, 0.45, -0.2])
def test_inertia_error_against_solve_ivp(inertia_error: float) -> None:
    """Eq (14): I' = I + ΔI·I in the plant's mass matrix."""
    got = simulate(0.5, X0, -0.2, inertia_error=inertia_error, max_step_s=1e-4)
    np.testing.assert_allclose(got, reference(0.5, X0, -0.2, inertia_error=inertia_error),
                               rtol=1e-9, atol=1e-9)
    nominal = reference(0.5, X0, -0.2)
    assert abs(got[0] - nominal[0]) > 1e-3


def test_external_torque_against_solve_ivp() -> None:
    """C1(t) acts on the body row of eq (1) and is evaluated at plant time."""
    seen: list[float] = []

    def c1(t: float) -> float:
        seen.append(t)
        return 0.4 * math.sin(6.0 * t)

    got = simulate(0.5, X0, 0.1, external_torque=c1, max_step_s=1e-4)
    np.testing.assert_allclose(got, reference(0.5, X0, 0.1, c1=c1), rtol=1e-9, atol=1e-9)
    assert min(seen) == 0.0 and max(seen) == pytest.approx(0.5)
    assert abs(got[0] - reference(0.5, X0, 0.1)[0]) > 1e-3


@pytest.mark.parametrize("command", [10.0, -10.0])
def test_torque_is_clamped_to_the_limit(command: float) -> None:
    """A command beyond ±limit acts as exactly ±limit on the wheel."""
    got = simulate(0.3, X0, command, torque_limit_nm=2.5, max_step_s=1e-4)
    np.testing.assert_allclose(got, reference(0.3, X0, math.copysign(2.5, command)),
                               rtol=1e-9, atol=1e-9)
    plant = Plant(P, torque_limit_nm=2.5)
    plant.set_torque(command)
    assert plant.torque_nm == math.copysign(2.5, command)
    plant.set_torque(1.0)
    assert plant.torque_nm == 1.0


def test_upright_at_rest_stays_there() -> None:
    plant = Plant(P)
    plant.advance(5.0)
    assert (plant.theta1, plant.theta1_dot, plant.theta2, plant.theta2_dot) == (0.0, 0.0, 0.0, 0.0)


def test_sub_steps_are_equal_and_bounded() -> None:
    """advance(dt) takes ceil(dt / max_step) equal RK4 steps: 10 ms at 1 ms equals ten 1 ms calls
    (to rounding), and 2.5 ms takes 3 steps of 2.5/3 ms, not 1+1+0.5."""
    a, b = Plant(P), Plant(P)
    for plant in (a, b):
        plant.set_state(*X0)
        plant.set_torque(0.3)
    a.advance(0.01)
    for _ in range(10):
        b.advance(0.001)
    np.testing.assert_allclose([a.theta1, a.theta2_dot], [b.theta1, b.theta2_dot], rtol=1e-13)
    seen: list[float] = []

    def record(t: float) -> float:
        seen.append(t)
        return 0.0

    plant = Plant(P, external_torque=record)
    plant.advance(0.0025)
    starts = sorted(set(seen))
    assert starts == pytest.approx([0.0, 0.0025 / 6, 0.0025 / 3, 0.0025 / 2, 0.0025 * 2 / 3,
                                    0.0025 * 5 / 6, 0.0025], abs=1e-15)


def test_nothing_happens_for_a_non_positive_interval() -> None:
    plant = Plant(P)
    plant.set_state(*X0)
    plant.advance(0.0)
    plant.advance(-1.0)
    assert (plant.t, plant.theta1) == (0.0, X0[0])


def test_max_step_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_step_s"):
        Plant(P, max_step_s=0.0)
