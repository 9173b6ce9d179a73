"""gpcd.cgpc and gpcd.cgpc_law: the constrained GPC against independent computations.

The plans are checked on the test's own extended model (scipy's ZOH, tests/test_gpc.py), the
optimum against scipy's SLSQP on the plain condensed criterion in the moves Δu (eq 5 with the
terminal weight, built here), never against the module's own matrices alone.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from gpcd.cgpc import CondensedQp, condense, plain_hessian
from gpcd.cgpc_law import ConstrainedLaw
from gpcd.config import parse
from gpcd.configreader import ConfigError
from gpcd.controller import make_step
from gpcd.gain import gain_for
from gpcd.gpc import compute_gain
from gpcd.model import PlantParams
from gpcd.runtime.telemetry import BASE_COLUMNS
from gpcd.safety import Supervisor
from gpcd.tools.runs import read_run
from gpcd.tools.simulate import run
from tests.extras import need_modules
from tests.test_gpc import diag_q, extended

need_modules("cgpc", "daqp")  # the cgpc extra (in the test extra too)

PLANT = PlantParams()


def qp_of(horizon: int = 100, moves: int | None = None, limit: float = 1.0,
          wheel: float | None = None, period_s: float = 0.01) -> CondensedQp:
    return condense(PLANT, period_s, horizon, 40.0, (1.0, 1.0, 1.0), moves or horizon, limit,
                    wheel)


def plan(qp: CondensedQp, x: np.ndarray, z: np.ndarray | None, period_s: float = 0.01
         ) -> tuple[np.ndarray, np.ndarray]:
    """u(k … k+N−1) and θ̇2(k+1 … k+N) of the law's plan, simulated on the test's own model:
    Δu(k+j) = −K_j x(k+j) + v_j for j < Nu, 0 after (v = 0 for an unconstrained cycle)."""
    a, b, _ = extended(period_s)
    n = qp.predict_u.shape[0]
    v = np.zeros(qp.moves) if z is None else qp.scale[:qp.moves] * z[:qp.moves]
    us: list[float] = []
    ws: list[float] = []
    xj = x.copy()
    for j in range(n):
        du = (-qp.gains[j] @ xj + v[j]) if j < qp.moves else 0.0
        xj = a @ xj + b[:, 0] * du
        us.append(xj[3])
        ws.append(xj[2])
    return np.array(us), np.array(ws)


def state(tilt_deg: float, w1: float = 0.0, w2: float = 0.0, u_prev: float = 0.0) -> np.ndarray:
    return np.array([math.radians(tilt_deg), w1, w2, u_prev])


def test_pre_stabilised_hessian_is_the_identity_where_the_plain_one_is_ill_conditioned() -> None:
    """The plain condensed Hessian at N = 100, T = 10 ms has cond ~1e7 (the issue's figure);
    written around the finite-horizon feedback and scaled it is I (cond 1)."""
    plain = plain_hessian(PLANT, 0.01, 100, 40.0, (1.0, 1.0, 1.0), 100)
    assert 1e6 < np.linalg.cond(plain) < 1e8
    qp = qp_of(wheel=400.0)
    assert np.linalg.cond(qp.hessian) == 1.0


def test_unconstrained_plan_is_the_gpc_command_and_the_qp_agrees() -> None:
    """Where no bound binds the law is gpc's Δu = −K x (the gain of eq 13 for N, Nu), and the QP,
    solved anyway, returns v = 0: its first move is the same to 1e-9 of the move."""
    import daqp

    for horizon, moves, period_s in ((100, 100, 0.01), (400, 10, 0.001)):
        qp = qp_of(horizon, moves, limit=2.5, wheel=1500.0, period_s=period_s)
        k = np.array(compute_gain(PLANT, period_s, horizon, 40.0, control_horizon=moves).K)
        np.testing.assert_array_equal(qp.gains[0], k)
        law = ConstrainedLaw(qp, 100)
        x = state(3.0, 0.1, 20.0, 0.05)
        du = law.delta_u(*x)
        assert law.solves == 0 and du == pytest.approx(-k @ x, rel=1e-12)
        off = qp.offset @ x
        z, _, flag, _ = daqp.solve(qp.hessian, qp.linear, qp.matrix, qp.upper - off,
                                   qp.lower - off)
        assert flag > 0
        assert abs(qp.scale[0] * z[0]) <= 1e-9 * abs(du)


def reference_first_move(x: np.ndarray, horizon: int, limit: float) -> float:
    """Δu(k) of min Σ y² + λ Σ Δu² + x_Nᵀ Q x_N subject to |u(k+j)| ≤ limit, written in the inputs
    U = u(k … k+N−1) (Δu = D U − u(k−1) e_0), where the bound is a box: a bounded linear least
    squares, solved by scipy's BVLS."""
    a, b, c = extended(0.01)
    q_half = np.sqrt(diag_q((1.0, 1.0, 1.0)))
    n = horizon
    powers = [np.eye(4)]
    for _ in range(n):
        powers.append(powers[-1] @ a)
    g = np.zeros((n, n))
    for j in range(1, n + 1):
        for i in range(j):
            g[j - 1, i] = (c @ powers[j - 1 - i] @ b).item()
    big_l = np.vstack([c @ powers[j] for j in range(1, n + 1)])
    c_bar = np.hstack([powers[n - 1 - i] @ b for i in range(n)])
    diff = np.eye(n) - np.eye(n, k=-1)  # Δu = diff U − u(k−1) e_0
    e0 = np.zeros(n)
    e0[0] = x[3]
    lhs = np.vstack([g @ diff, np.sqrt(40.0) * diff, q_half @ c_bar @ diff])
    rhs = np.concatenate([g @ e0 - big_l @ x, np.sqrt(40.0) * e0,
                          q_half @ (c_bar @ e0 - powers[n] @ x)])
    res = lsq_linear(lhs, rhs, bounds=(-limit, limit), method="bvls", tol=1e-14)
    assert res.success
    return float(res.x[0] - x[3])


@pytest.mark.parametrize("tilt_deg", [12.0, 16.0])
def test_first_move_is_the_constrained_optimum(tilt_deg: float) -> None:
    """Near the bound the torque limit binds over the horizon: the law's move is the optimum of
    the constrained criterion found independently (N = 30, |u| ≤ 1 N m), and not gpc's."""
    qp = qp_of(30, limit=1.0)
    law = ConstrainedLaw(qp, 1000)
    x = state(tilt_deg, u_prev=0.2)
    du = law.delta_u(*x)
    assert law.solves == 1 and law.fallbacks == 0
    assert du == pytest.approx(reference_first_move(x, 30, 1.0), rel=1e-5, abs=1e-7)
    assert abs(du - (-qp.gains[0] @ x)) > 5e-3  # 1000 times the agreement above


@pytest.mark.parametrize(("horizon", "moves", "period_s", "x"), [
    (100, 100, 0.01, state(16.7)),
    (100, 100, 0.01, state(-9.0, -0.5, -300.0, -0.4)),
    (400, 10, 0.001, state(10.0, 0.3, 350.0, 0.6)),
])
def test_every_predicted_step_within_the_bounds(horizon: int, moves: int, period_s: float,
                                                x: np.ndarray) -> None:
    """The returned plan, simulated on the test's model: |u(k+j)| ≤ τmax for every j < N, and
    |θ̇2(k+j)| ≤ ω + s for every j ≤ N with the plan's slack s ≥ 0."""
    limit, wheel = 1.0, 400.0
    qp = qp_of(horizon, moves, limit, wheel, period_s)
    law = ConstrainedLaw(qp, 1000)
    law.delta_u(*x)
    assert law.solves == 1 and law.fallbacks == 0 and law.z is not None
    us, ws = plan(qp, x, law.z, period_s)
    free_us, free_ws = plan(qp, x, None, period_s)
    assert np.abs(free_us).max() > limit or np.abs(free_ws).max() > wheel  # a bound was active
    assert np.abs(us).max() <= limit + 1e-6
    slack = qp.scale[-1] * law.z[-1]
    assert slack >= -1e-9
    assert np.abs(ws).max() <= wheel + slack + 1e-6
    np.testing.assert_allclose(us, qp.predict_u @ x + qp.predict_u_z @ law.z, atol=1e-8)


def test_a_start_already_over_the_wheel_bound_stays_feasible_via_the_slack() -> None:
    """θ̇2 = 600 rad/s against a 400 rad/s bound: no plan can meet it at once, the QP still
    solves (no fallback), with a positive slack and the torque bound hard."""
    qp = qp_of(100, limit=1.0, wheel=400.0)
    law = ConstrainedLaw(qp, 1000)
    x = state(2.0, 0.0, 600.0, 0.0)
    law.delta_u(*x)
    assert law.solves == 1 and law.fallbacks == 0 and law.z is not None
    slack = qp.scale[-1] * law.z[-1]
    us, ws = plan(qp, x, law.z)
    assert slack > 100.0
    assert np.abs(us).max() <= 1.0 + 1e-6
    assert np.abs(ws).max() <= 400.0 + slack + 1e-6


def test_iteration_cap_falls_back_to_the_clamped_law_and_counts_it() -> None:
    """Cap 1 on an active problem: the solver stops, the step applies gpc's clamped command,
    and the counter says so; a cycle with no active bound does not count."""
    cfg = parse("controller: {kind: cgpc, horizon: 100, constraints: {max_iterations: 1}}\n"
                "motor: {torque_per_volt: 0.1, voltage_limit: 10}\n", "<t>")
    step = make_step(cfg, gain_for(cfg), Supervisor(armed=True))
    assert step.law is not None
    x = state(16.0)
    du = step.law.delta_u(*x)
    assert step.qp_fallbacks == 1 and step.law.iterations <= 1
    assert du == pytest.approx(-np.array(gain_for(cfg).K) @ x, rel=1e-12)
    step.law.delta_u(*state(0.5))
    assert step.qp_fallbacks == 1


def test_in_real_time_a_solve_is_bounded_in_time_and_a_cut_one_falls_back() -> None:
    """The daemon's step (``realtime``) gives DAQP max_solve_share × period as its time limit;
    simulate's does not (its results must not depend on the machine). A solve of ~400
    iterations near the wheel bound (~10 ms at N = Nu = 100), cut by a limit it cannot meet,
    applies the clamped gpc command and counts a fallback."""
    text = ("controller: {kind: cgpc, horizon: 100, constraints: {wheel_speed_rad_s: 400, "
            "max_solve_share: SHARE}}\nmotor: {voltage_limit: 2.2}\n")
    cfg = parse(text.replace("SHARE", "0.2"), "<t>")
    realtime = make_step(cfg, gain_for(cfg), Supervisor(armed=True), realtime=True).law
    lockstep = make_step(cfg, gain_for(cfg), Supervisor(armed=True)).law
    assert realtime is not None and lockstep is not None
    assert realtime.model.settings["time_limit"] == pytest.approx(0.002)
    assert lockstep.model.settings["time_limit"] == 0.0
    x = (math.radians(8.6), 0.0, 380.0, 0.55)
    lockstep.delta_u(*x)
    assert lockstep.fallbacks == 0 and lockstep.iterations > 100
    cut = make_step(parse(text.replace("SHARE", "0.01"), "<t>"), gain_for(cfg),
                    Supervisor(armed=True), realtime=True).law
    assert cut is not None
    cut.model.settings = {"iter_limit": 1000, "time_limit": 1e-9}  # no solve meets it
    du = cut.delta_u(*x)
    assert cut.fallbacks == 1
    assert du == pytest.approx(-np.array(gain_for(cfg).K) @ np.array(x), rel=1e-12)


def test_simulated_recovery_counts_fallbacks_in_the_telemetry(tmp_path: Path) -> None:
    """The ``qp_fallbacks`` column (last of the base columns) carries the law's counter."""
    assert BASE_COLUMNS[-1] == "qp_fallbacks"
    cfg = parse("controller: {kind: cgpc, horizon: 100, constraints: {max_iterations: 1}}\n"
                "motor: {torque_per_volt: 0.1, voltage_limit: 10}\n"
                "sim: {initial_tilt_deg: 12}\n", "<t>")
    run(cfg, 1.0, tmp_path / "run.csv", keep_columns=False)
    counts = read_run(tmp_path / "run.csv", ("qp_fallbacks",))["qp_fallbacks"]
    assert counts[0] >= 1 and np.all(np.diff(counts) >= 0)


def test_cgpc_recovers_beyond_the_clamped_gpc() -> None:
    """From 16.5° at 1 N m (96 % of the static bound asin(τ/m̄l g) = 17.2°) cgpc recovers with
    ideal sensors and the 1500 rad/s wheel fault armed; the clamped gpc of the same N falls."""
    def final(kind: str) -> tuple[str | None, float]:
        cfg = parse(f"controller: {{kind: {kind}, horizon: 100}}\n"
                    "motor: {torque_per_volt: 0.1, voltage_limit: 10}\n"
                    "sim: {initial_tilt_deg: 16.5, sensors: ideal}\n", "<t>")
        s = run(cfg, 6.0, keep_columns=False).summary
        return s.fault, s.final_tilt_deg

    fault, tilt = final("cgpc")
    assert fault is None and abs(tilt) <= 0.5
    assert final("gpc")[0] is not None


def test_cgpc_equals_gpc_on_a_run_with_no_active_bound() -> None:
    """From 3° (no bound ever binds) the two laws command the same torque to 1e-6 relative."""
    runs = {kind: run(parse(f"controller: {{kind: {kind}, horizon: 100}}\n"
                            "sim: {initial_tilt_deg: 3}\n", "<t>"), 2.0).columns["u"]
            for kind in ("gpc", "cgpc")}
    np.testing.assert_allclose(runs["cgpc"], runs["gpc"], rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize(("text", "key", "reason"), [
    ("controller: {horizon: 40, control_horizon: 41}\n", "controller.control_horizon", "<= 40"),
    ("controller: {control_horizon: 0}\n", "controller.control_horizon", ">= 1"),
    ("controller: {control_horizon: 2.5}\n", "controller.control_horizon", "integer"),
    ("controller: {kind: lqr, control_horizon: 10}\n", "controller.control_horizon",
     "does not apply to kind lqr"),
    ("controller: {constraints: {wheel_speed_rad_s: 400}}\n", "controller.constraints",
     "cgpc only"),
    ("controller: {kind: cgpc, constraints: {wheel_speed_rad_s: 0}}\n",
     "controller.constraints.wheel_speed_rad_s", "> 0"),
    ("controller: {kind: cgpc, constraints: {max_iterations: 0}}\n",
     "controller.constraints.max_iterations", ">= 1"),
    ("controller: {kind: cgpc, constraints: {max_iterations: 20000}}\n",
     "controller.constraints.max_iterations", "<= 10000"),
    ("controller: {kind: cgpc, constraints: {max_solve_share: 1.5}}\n",
     "controller.constraints.max_solve_share", "<= 0.9"),
    ("controller: {kind: cgpc, constraints: {wheel_speed: 400}}\n",
     "controller.constraints.wheel_speed", "unknown key"),
])
def test_config_errors_are_one_line_naming_the_key(text: str, key: str, reason: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse(text, "c.yaml")
    message = str(err.value)
    assert "\n" not in message and key in message and reason in message


def test_packaged_cgpc_config() -> None:
    """config/cgpc.yaml: kind cgpc, N = 100, Nu = 10, λ = 40, the 1500 rad/s wheel fault armed."""
    cfg = parse((Path(__file__).parents[1] / "config" / "cgpc.yaml").read_text(), "cgpc.yaml")
    c = cfg.controller
    assert (c.kind, c.horizon, c.moves, c.lambda_) == ("cgpc", 100, 10, 40.0)
    assert cfg.safety.max_wheel_speed_rad_s == 1500.0


def test_configured_control_horizon_sets_the_gpc_gain() -> None:
    """``controller.control_horizon`` reaches the gain of kind gpc (and cgpc's fallback)."""
    for kind in ("gpc", "cgpc"):
        cfg = parse(f"controller: {{kind: {kind}, horizon: 60, control_horizon: 12}}\n", "<t>")
        assert gain_for(cfg).K == compute_gain(PLANT, 0.01, 60, 40.0, control_horizon=12).K
    assert gain_for(parse("controller: {horizon: 60}\n", "<t>")).K \
        == compute_gain(PLANT, 0.01, 60, 40.0).K


def test_the_law_retains_nothing_per_call() -> None:
    """Over 2000 calls, solving and not, the interpreter's allocated blocks stay flat: what DAQP's
    binding allocates per solve (the solution it returns) replaces the last one."""
    import sys

    law = ConstrainedLaw(qp_of(100, limit=1.0, wheel=400.0), 1000)
    states = [state(16.0 - 0.001 * i, 0.0, 300.0) for i in range(10)] + [state(0.5)] * 10
    for x in states:
        law.delta_u(*x)
    before = sys.getallocatedblocks()
    for _ in range(100):
        for x in states:
            law.delta_u(*x)
    assert law.solves > 1000
    assert sys.getallocatedblocks() - before <= 5


def test_a_horizon_changed_below_the_control_horizon_is_refused_by_key() -> None:
    """A config changed after reading (a sweep over N) with Nu > N: refused naming the key."""
    from dataclasses import replace

    from gpcd.gain import GainRefused

    cfg = parse("controller: {kind: cgpc, horizon: 60, control_horizon: 30}\n", "c.yaml")
    short = replace(cfg, controller=replace(cfg.controller, horizon=20))
    with pytest.raises(GainRefused, match="controller.control_horizon: 30 moves exceed"):
        gain_for(short)
