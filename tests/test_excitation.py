"""``controller.excitation`` (issue 10): a PRBS torque added to the law's command while running
only — before the clamp, part of the next step's u(k−1) — bounded at 20 % of the torque limit,
recorded in the telemetry's ``excitation`` column, and absent it the step is exactly as before."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from drivers.base import Sample
from gpcd.config import ExcitationConfig, parse
from gpcd.configreader import ConfigError
from gpcd.controller import ControllerStep
from gpcd.estimator import DifferenceEstimator
from gpcd.excitation import Prbs
from gpcd.gpc import Gain
from gpcd.runtime.telemetry import BASE_COLUMNS
from gpcd.safety import RUNNING, Limits, Supervisor
from gpcd.tools.runs import read_run
from gpcd.tools.simulate import run

Cli = Callable[[list[Any]], Any]
K = (-2.0, -0.5, 0.01, 0.25)
MS = 1_000_000
LIMITS = Limits(engage_tilt_rad=math.radians(20.0), max_tilt_rad=math.radians(35.0),
                max_wheel_speed_rad_s=1500.0, sensor_timeout_ns=50 * MS, max_overruns=10)
ROOT = Path(__file__).resolve().parents[1]


def sample(value: float, stamp_ns: int) -> Sample:
    s = Sample()
    s.value, s.stamp_ns = value, stamp_ns
    return s


def make(amplitude_nm: float | None, *, armed: bool = True, limit_nm: float = 2.5,
         k: tuple[float, ...] = K, hold_s: float = 0.01) -> ControllerStep:
    prbs = None if amplitude_nm is None else Prbs(
        ExcitationConfig(amplitude_nm=amplitude_nm, period_s=hold_s, seed=3), 0.01)
    step = ControllerStep(Gain(k, 0.01, 40, 40.0, 0.9), limit_nm, DifferenceEstimator(),
                          LIMITS, Supervisor(armed=armed), prbs)
    step.reset(0)
    return step


def drive(step: ControllerStep, angles: list[float]) -> list[tuple[float, float]]:
    """(u, excitation) of one step per angle, 10 ms apart."""
    out = []
    for n, th in enumerate(angles):
        u = step.step(sample(th, n * 10 * MS), sample(0.01 * n, n * 10 * MS), n * 10 * MS)
        out.append((u, step.excitation_nm))
    return out


def test_config_default_off_period_default_the_control_period() -> None:
    assert parse("", "<t>").controller.excitation is None
    c = parse("controller: {period_s: 0.005, excitation: {kind: prbs, amplitude_nm: 0.1}}\n",
              "<t>")
    assert c.controller.excitation == ExcitationConfig("prbs", 0.1, 0.005, 0)


@pytest.mark.parametrize("text, key, reason", [
    ("controller: {excitation: {amplitude_nm: 0.51}}\n", "controller.excitation.amplitude_nm",
     "20% of the torque limit"),
    ("controller: {excitation: {amplitude_nm: 0.2, period_s: 0.001}}\n",
     "controller.excitation.period_s", ">= 0.01"),
    ("controller: {excitation: {kind: sine}}\n", "controller.excitation.kind", "prbs"),
    ("controller: {excitation: {amp: 1}}\n", "controller.excitation.amp", ""),
])
def test_bad_excitations_are_refused(text: str, key: str, reason: str) -> None:
    """The default torque limit is 2.5 N m: 0.51 N m is over 20 %."""
    assert parse("", "<t>").motor.torque_limit_nm == pytest.approx(2.5)
    with pytest.raises(ConfigError, match=f"{key}: .*{reason}"):
        parse(text, "<t>")
    parse("controller: {excitation: {amplitude_nm: 0.5}}\n", "<t>")  # exactly 20 %: taken


def test_the_sequence_is_binary_held_seeded() -> None:
    a = Prbs(ExcitationConfig(amplitude_nm=0.05, period_s=0.03, seed=1), 0.01)
    values = [a.next() for _ in range(3000)]
    assert set(values) == {0.05, -0.05}
    assert all(values[i] == values[i + 1] == values[i + 2] for i in range(0, 3000, 3))
    assert 0.4 < values.count(0.05) / 3000 < 0.6
    b = Prbs(ExcitationConfig(amplitude_nm=0.05, period_s=0.03, seed=1), 0.01)
    assert [b.next() for _ in range(3000)] == values
    c = Prbs(ExcitationConfig(amplitude_nm=0.05, period_s=0.03, seed=2), 0.01)
    assert [c.next() for _ in range(3000)] != values
    a.reset()
    assert [a.next() for _ in range(30)] == values[:30]


def test_running_adds_it_before_the_clamp_and_it_is_the_next_u_prev() -> None:
    plain, excited = make(None), make(0.2)
    angles = [0.1, 0.09, 0.08, 0.075, 0.07]
    a, b = drive(plain, angles), drive(excited, angles)
    prbs = Prbs(ExcitationConfig(amplitude_nm=0.2, period_s=0.01, seed=3), 0.01)
    u_prev = 0.0
    for n, ((_, e), (ue, ee)) in enumerate(zip(a, b)):
        assert e == 0.0 and ee == prbs.next()
        th = angles[n]
        w1 = 0.0 if n == 0 else (angles[n] - angles[n - 1]) / 0.01
        w2 = 0.0 if n == 0 else 1.0
        assert ue == pytest.approx(u_prev - (K[0] * th + K[1] * w1 + K[2] * w2 + K[3] * u_prev)
                                   + ee, rel=1e-12)
        u_prev = ue
    assert [u for u, _ in a] != [u for u, _ in b]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_clamp_holds_with_the_excitation(sign: float) -> None:
    step = make(0.5, k=(-100.0, 0.0, 0.0, 0.0), limit_nm=1.0)
    for u, e in drive(step, [sign * 0.05] * 50):
        assert abs(u) <= 1.0 and abs(e) == 0.5
    assert step.u_nm == sign * 1.0


def test_never_while_disarmed_or_idle() -> None:
    disarmed = make(0.2, armed=False)
    assert drive(disarmed, [0.0] * 20) == [(0.0, 0.0)] * 20
    idle = make(0.2, armed=False)
    idle.supervisor.arm()
    got = drive(idle, [0.5] * 20 + [0.1])  # beyond the 20° engage window, then within it
    assert got[:20] == [(0.0, 0.0)] * 20 and abs(got[20][1]) == 0.2
    assert idle.supervisor.state == RUNNING
    idle.supervisor.latch("test")
    assert idle.step(sample(0.1, 210 * MS), sample(0.0, 210 * MS), 210 * MS) == 0.0
    assert idle.excitation_nm == 0.0


def test_the_step_allocates_nothing_with_the_excitation() -> None:
    step = make(0.2)
    s1, s2 = sample(0.0, 0), sample(0.0, 0)
    samples = []
    for n in range(60_000):
        s1.stamp_ns = s2.stamp_ns = n * 10 * MS
        step.step(s1, s2, n * 10 * MS)
        if n % 10_000 == 0:
            samples.append(sys.getallocatedblocks())
    assert step.supervisor.state == RUNNING
    assert max(samples[1:]) - min(samples[1:]) < 20, samples


def test_the_column_is_recorded_and_zero_when_off(tmp_path: Path) -> None:
    assert "excitation" in BASE_COLUMNS
    cfg = parse("controller: {excitation: {amplitude_nm: 0.05, period_s: 0.02}}\n"
                "sim: {initial_tilt_deg: 2}\n", "<t>")
    run(cfg, 2.0, tmp_path / "run.csv", keep_columns=False)
    rows = read_run(tmp_path / "run.csv", ("excitation", "state", "u"))
    assert set(rows["excitation"][rows["state"] == "running"]) == {0.05, -0.05}
    off = run(parse("sim: {initial_tilt_deg: 2}\n", "<t>"), 1.0).columns
    assert (off["excitation"] == 0.0).all()


def test_simulate_json_on_config_sim_yaml_is_unchanged(cli: Cli) -> None:
    """The figures ``gpcd simulate --json`` printed on ``config/sim.yaml`` before the excitation
    existed, the numbers to 1e-12 relative: their last bits move with numpy's and scipy's
    versions (the final tilt, ~1e-24°, moved in its 7th digit on numpy 2.4.6 / scipy 1.17.1), a
    change of behaviour does not hide in them."""
    r = cli(["simulate", "--config", ROOT / "config" / "sim.yaml", "--json"])
    assert r.status == 0
    summary = json.loads(r.out)
    assert (summary.pop("stable"), summary.pop("fault")) == (True, None)
    assert summary.pop("torque_ripple_nm") < 1e-12  # added later: the torque at rest
    assert summary == pytest.approx({
        "final_tilt_deg": -4.584078074852692e-24, "settling_time_s": 1.0,
        "peak_torque_nm": 1.9489050104454235, "peak_wheel_speed_rad_s": 661.0107634165652,
        "steps": 1000}, rel=1e-12, abs=1e-18)
