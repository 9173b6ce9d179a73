"""gpcd.sweep: grids, parameters, exact reproduction from the seed, and the executors."""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import pytest

from gpcd import simulate
from gpcd.cli import main
from gpcd.config import parse
from gpcd.configreader import ConfigError
from gpcd.sweep import (
    GAIN_REFUSED,
    Axis,
    SweepError,
    apply,
    parse_axis,
    point_seed,
    run_sweep,
    simulate_point,
    static_bound_deg,
)

REALISTIC = "sim: {sensors: realistic, seed: 21}\n"


def test_parse_axis_grids_and_errors() -> None:
    assert parse_axis("initial_tilt_deg=0:30:4").values == (0.0, 10.0, 20.0, 30.0)
    assert parse_axis("horizon=20,40").values == (20.0, 40.0)
    for bad in ("tilt=0:1:2", "horizon", "lambda=1:2", "lambda=a,b", "lambda=0:1:0"):
        with pytest.raises(SweepError):
            parse_axis(bad)


def test_apply_widens_the_engage_window_to_the_tilt() -> None:
    c = apply(parse("{}", "t"), "initial_tilt_deg", 30.0)
    assert c.sim.initial_tilt_deg == 30.0
    assert c.safety.engage_tilt_deg > 30.0 and c.safety.max_tilt_deg > c.safety.engage_tilt_deg
    assert apply(parse("{}", "t"), "initial_tilt_deg", 5.0).safety == parse("{}", "t").safety


def test_apply_torque_limit_sets_the_motor_and_the_sim_drive() -> None:
    c = apply(parse(REALISTIC, "t"), "torque_limit_nm", 0.5)
    assert c.motor.torque_limit_nm == pytest.approx(0.5)
    assert c.sim.sensor_model.drive.torque_limit_nm == pytest.approx(0.5)
    assert static_bound_deg(c) == pytest.approx(math.degrees(math.asin(0.5 / (c.plant.ml * 9.81))))


def test_a_point_is_the_simulation_of_its_config() -> None:
    base = parse(REALISTIC, "t")
    p = simulate_point(base, "inertia_error", "initial_tilt_deg", 2.0, 7, 0.3, 12.0)
    config = apply(apply(base, "inertia_error", 0.3), "initial_tilt_deg", 12.0)
    config = replace(config, sim=replace(config.sim, seed=point_seed(21, 7)))
    s = simulate.run(config, 2.0).summary
    assert (p.stable, p.fault, p.peak_torque_nm, p.final_tilt_deg) == (
        s.stable, s.fault, s.peak_torque_nm, s.final_tilt_deg)


def test_a_refused_gain_is_an_unstable_point() -> None:
    p = simulate_point(parse("{}", "t"), "period_s", "horizon", 1.0, 0, 0.001, 40.0)
    assert not p.stable and p.fault == GAIN_REFUSED


def _csv(result: object, path: Path) -> str:
    result.write_csv(path)  # type: ignore[attr-defined]
    return path.read_text()


X = Axis("initial_tilt_deg", (5.0, 25.0, 40.0))
Y = Axis("inertia_error", (0.0, 0.8))


def test_a_sweep_reproduces_exactly_from_its_seed_whatever_the_executor(tmp_path: Path) -> None:
    with ThreadPoolExecutor(max_workers=3) as pool:
        a = run_sweep(REALISTIC, "t", X, Y, 2.0, executor=pool, workers=3)
    b = run_sweep(REALISTIC, "t", X, Y, 2.0, workers=2)  # the default process pool
    assert _csv(a, tmp_path / "a.csv") == _csv(b, tmp_path / "b.csv")
    other = run_sweep(REALISTIC.replace("seed: 21", "seed: 22"), "t", X, Y, 2.0, workers=1)
    assert [p.seed for p in other.points] != [p.seed for p in a.points]
    assert _csv(other, tmp_path / "c.csv") != _csv(a, tmp_path / "a.csv")
    assert [p.index for p in a.points] == list(range(6))
    assert [(p.x, p.y) for p in a.points[:3]] == [(5.0, 0.0), (25.0, 0.0), (40.0, 0.0)]


def test_the_summary_and_the_paper_controller_at_the_static_bound() -> None:
    r = run_sweep("{}", "t", Axis("initial_tilt_deg", (10.0, 50.0)),
                  Axis("lambda", (40.0,)), 3.0, workers=1)
    s = r.summary()
    assert s["points"] == 2 and s["static_bound_deg"] == pytest.approx(47.6, abs=0.05)
    # 50° is beyond asin(2.5 / m̄l g): no controller can hold it; 10° the paper's holds.
    assert [p.stable for p in r.points] == [True, False]
    assert s["by_y"][0]["initial_tilt_deg_range"] == [10.0, 10.0]


def test_sweep_command_writes_csv_json_and_png(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    out, png = tmp_path / "s.csv", tmp_path / "s.png"
    status = main(["sweep", "--x", "initial_tilt_deg=0:20:2", "--y", "horizon=20,40",
                   "--duration", "1", "--workers", "1", "--out", str(out), "--png", str(png),
                   "--json", "--quiet"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["points"] == 4
    assert out.read_text().splitlines()[0].startswith("index,initial_tilt_deg,horizon,seed")
    assert png.stat().st_size > 10_000


def test_sweep_command_refuses_bad_axes() -> None:
    assert main(["sweep", "--x", "nope=0:1:2", "--y", "horizon=20,40"]) == 2
    assert main(["sweep", "--x", "horizon=1:2:2", "--y", "horizon=20,40", "--quiet"]) == 2


def test_the_dask_executor_on_a_local_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        a = run_sweep(REALISTIC, "t", X, Y, 2.0, executor=client.get_executor(), workers=2)
    b = run_sweep(REALISTIC, "t", X, Y, 2.0, workers=1)
    assert _csv(a, tmp_path / "a.csv") == _csv(b, tmp_path / "b.csv")


def test_sweep_command_on_a_dask_scheduler(capsys: pytest.CaptureFixture[str]) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        status = main(["sweep", "--x", "initial_tilt_deg=5,40", "--y", "inertia_error=0",
                       "--duration", "2", "--dask", cluster.scheduler_address, "--json",
                       "--quiet"])
    assert status == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["points"] == 2 and summary["stable_points"] == 1



def test_swept_values_are_bounded_like_the_config() -> None:
    """A grid reaching a value the config would refuse is refused before anything runs."""
    for bad in ("inertia_error=-1.5:0:3", "period_s=-0.01,0.01", "lambda=-5,40",
                "torque_limit_nm=-1:1:3"):
        with pytest.raises(SweepError, match="must be in"):
            parse_axis(bad)


def test_a_config_on_real_drivers_is_an_error_not_a_refused_gain(tmp_path: Path) -> None:
    rig = (Path(__file__).resolve().parent.parent / "config" / "rig.yaml").read_text()
    with ThreadPoolExecutor(1) as pool, pytest.raises(ConfigError, match="kind: sim"):
        run_sweep(rig, "rig.yaml", parse_axis("lambda=40"), parse_axis("horizon=40"), 1.0,
                  executor=pool, workers=1)
