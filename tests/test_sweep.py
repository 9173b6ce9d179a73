"""gpcd.tools.sweep: grids, parameters, exact reproduction from the seed, and the executors."""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from gpcd.cli import main
from gpcd.config import parse
from gpcd.configreader import ConfigError
from gpcd.tools import simulate
from gpcd.tools.sweep import (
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


def test_integer_parameters_refuse_fractional_values(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    """``horizon=1.5:40:3`` would run N = 2 and 21 while reporting 1.5 and 20.75: refused."""
    for bad in ("horizon=1.5:40:3", "horizon=20,40.5"):
        with pytest.raises(SweepError, match="horizon takes whole numbers"):
            parse_axis(bad)
    assert parse_axis("horizon=10:40:4").values == (10.0, 20.0, 30.0, 40.0)
    assert main(["sweep", "--x", "horizon=1.5:40:3", "--y", "lambda=40", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "horizon" in err and "1.5" in err
    assert apply(parse("{}", "t"), "horizon", 20.0).controller.horizon == 20


def test_a_wheel_overspeed_is_not_a_fall_on_the_map() -> None:
    """The heat map: a category and a colour per outcome, the legend in the cells' colours, and
    axes with units."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    from gpcd.tools.sweep import OUTCOMES, Point, SweepResult, map_figure, outcome

    def point(i: int, stable: bool, fault: str | None) -> Point:
        return Point(i, float(i), 0.0, 0, stable, fault, 1.0 if stable else None, 0.0, 0.0, 0.0)

    faults = [None, "tilt 40.1 deg beyond max_tilt_deg 35 deg",
              "wheel speed 1501 rad/s beyond max_wheel_speed_rad_s 1500 rad/s", GAIN_REFUSED,
              "inclinometer silent for 0.05 s"]
    points = [point(0, True, None)] + [point(i + 1, False, f) for i, f in enumerate(faults)]
    assert [outcome(p) for p in points] == [None, 0, 1, 2, 3, 4]
    assert OUTCOMES[1][0] == "fell" and OUTCOMES[2][0] == "wheel overspeed"
    assert len({c for _, c in OUTCOMES}) == len(OUTCOMES)
    r = SweepResult(Axis("initial_tilt_deg", tuple(float(i) for i in range(6))),
                    Axis("inertia_error", (0.0,)), points, 2.0, None, 3.4)
    fig = map_figure([r], ["gpc"])
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        assert ax.get_xlabel() == "initial tilt θ1(0) [deg]"
        assert "[" in ax.get_xlabel() and "ΔI" in ax.get_ylabel()
        cells = ax.collections[0].get_facecolors()  # the outcome layer, row-major
        legend = {t.get_text(): h.get_facecolor()
                  for t, h in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles)}
        assert set(legend) == {name for name, _ in OUTCOMES}
        for i, (name, colour) in enumerate(OUTCOMES):
            assert tuple(cells[i + 1]) == pytest.approx(to_rgba(colour))
            assert tuple(legend[name]) == pytest.approx(tuple(cells[i + 1]))
        assert "1 fell, 1 wheel overspeed" in ax.get_title()
    finally:
        plt.close(fig)


def _children(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(entry.name))
    return kids


def _reap(workers: list[int]) -> None:
    """End workers a failing test left behind (by pid), so they do not outlive the run."""
    import os
    import signal

    for w in workers:
        if _alive(w):
            os.kill(w, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _sweep_until_some_points(tmp_path: Path) -> tuple[Any, list[str], list[int]]:
    """A 2-worker sweep of 64 points in a subprocess, once a few have finished."""
    import signal
    import subprocess
    import sys
    import threading
    import time

    out = tmp_path / "points.csv"
    proc = subprocess.Popen([sys.executable, "-m", "gpcd", "sweep", "--x",
                             "initial_tilt_deg=0:30:8", "--y", "inertia_error=0:0.7:8",
                             "--duration", "4", "--workers", "2", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # Ctrl-C's default, even under a shell that ignores it in background
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err: list[str] = []
    assert proc.stderr is not None
    stderr = proc.stderr
    threading.Thread(target=lambda: err.extend(iter(lambda: stderr.read(1), "")),
                     daemon=True).start()
    deadline = time.monotonic() + 60
    while "sweep " not in "".join(err) or "sweep 0/" in "".join(err).split("\r")[-1]:
        assert proc.poll() is None and time.monotonic() < deadline, "".join(err)
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert len(workers) >= 2
    return proc, err, workers


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_a_signal_ends_the_workers_and_writes_the_finished_points(tmp_path: Path,
                                                                  signame: str) -> None:
    """SIGTERM (systemd, kill) or Ctrl-C: no worker survives the parent, the points finished
    are written, exit 128 + the signal's number."""
    import signal
    import time

    proc, err, workers = _sweep_until_some_points(tmp_path)
    signum = getattr(signal, signame)
    proc.send_signal(signum)
    try:
        assert proc.wait(timeout=30) == 128 + signum
        time.sleep(0.2)
        assert [w for w in workers if _alive(w)] == []
    finally:
        _reap(workers)
    text = "".join(err)
    assert "Traceback" not in text and "interrupted after" in text, text
    rows = (tmp_path / "points.csv").read_text().splitlines()
    finished = int(text.split("interrupted after ")[1].split()[0])
    assert 1 <= finished < 64 and len(rows) == 1 + finished
    assert rows[0].startswith("index,initial_tilt_deg,inertia_error")


def test_a_killed_sweep_leaves_no_worker(tmp_path: Path) -> None:
    """SIGKILL: no handler runs, yet the workers end with their parent (PR_SET_PDEATHSIG)."""
    import signal
    import time

    proc, _, workers = _sweep_until_some_points(tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.monotonic() + 5
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        assert [w for w in workers if _alive(w)] == []
    finally:
        _reap(workers)


@pytest.mark.parametrize(("option", "name", "words"), [
    ("--png", "map.xyz", "format 'xyz'"), ("--png", "points.csv", "a CSV is not a figure"),
    ("--png", "no/map.png", "no such folder"), ("--out", "no/points.csv", "no such folder"),
    ("--out", ".", "is a folder"),
])
def test_the_outputs_are_checked_before_the_sweep_runs(
        option: str, name: str, words: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import gpcd.tools.sweep

    monkeypatch.setattr(gpcd.tools.sweep, "run_sweep", lambda *a, **k: pytest.fail("it ran"))
    target = tmp_path / name
    assert main(["sweep", "--x", "lambda=40", "--y", "horizon=40", "--quiet", option,
                 str(target)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and option in err
    assert "Traceback" not in err and "Error:" not in err


def test_an_axis_has_a_bounded_number_of_values() -> None:
    with pytest.raises(SweepError, match="at most 10000 values"):
        parse_axis("lambda=1:2:100000000000")  # not a 745 GiB allocation
    with pytest.raises(SweepError, match="at most 10000 values"):
        parse_axis("lambda=" + ",".join(["40"] * 10_001))


def test_dask_executor_is_the_local_pool_without_an_address() -> None:
    """No --dask: None, which run_sweep takes for its local process pool."""
    from gpcd.tools.sweep import dask_executor

    with dask_executor(None) as executor:
        assert executor is None


def _grid_result(stable: list[list[bool]], xs: tuple[float, ...],
                 ys: tuple[float, ...]) -> Any:
    """A SweepResult with the given stable grid (rows y, columns x), no simulation."""
    from gpcd.tools.sweep import Point, SweepResult

    points = [Point(iy * len(xs) + ix, x, y, 0, stable[iy][ix], None, None, 0.0, 0.0, 0.0)
              for iy, y in enumerate(ys) for ix, x in enumerate(xs)]
    return SweepResult(Axis("initial_tilt_deg", xs), Axis("inertia_error", ys), points, 1.0,
                       None, 3.38)


def test_the_summary_reports_the_contiguous_run_and_a_box_only_when_full() -> None:
    """A hole in a row: the interval is the run through tilt 0, not the span; a stable point far
    out is in the bounding box but there is no stable box, since not every point inside is."""
    xs, ys = (0.0, 5.0, 10.0, 15.0, 20.0), (-0.5, 0.0)
    s = _grid_result([[True, True, False, True, False],
                      [True, True, True, False, False]], xs, ys).summary()
    assert s["x"]["anchor"] == 0.0
    a, b = s["by_y"]
    assert a["initial_tilt_deg_interval"] == [0.0, 5.0]
    assert a["initial_tilt_deg_range"] == [0.0, 15.0] and a["all_stable_in_range"] is False
    assert b["initial_tilt_deg_interval"] == [0.0, 10.0] and b["all_stable_in_range"] is True
    assert s["bounding_box"] == {"initial_tilt_deg": [0.0, 15.0], "inertia_error": [-0.5, 0.0]}
    assert s["stable_box"] is None and s["box_all_stable"] is False
    full = _grid_result([[True, True, False, False, False],
                         [True, True, False, False, False]], xs, ys).summary()
    assert full["stable_box"] == {"initial_tilt_deg": [0.0, 5.0], "inertia_error": [-0.5, 0.0]}


def test_an_unstable_anchor_has_no_interval() -> None:
    """Only the trivially stable tilt 0 away from the anchor does not make an interval."""
    s = _grid_result([[False, True, True]], (-5.0, 0.0, 5.0), (0.0,)).summary()
    assert s["by_y"][0]["initial_tilt_deg_interval"] == [0.0, 5.0]
    s = _grid_result([[True, False, True]], (-5.0, 0.0, 5.0), (0.0,)).summary()
    assert s["by_y"][0]["initial_tilt_deg_interval"] is None


def test_bisection_finds_a_known_edge_to_the_tolerance() -> None:
    """A fake stability test with its edge at 12.34: the edge within tol, lo stable, hi not,
    and log2(range / tol) + 2 evaluations; in either direction of the bracket."""
    from gpcd.tools.edge import EdgeSpec, bisect_row

    calls: list[float] = []

    def stable(v: float) -> tuple[bool, str | None]:
        calls.append(v)
        return (v <= 12.34, None if v <= 12.34 else "tilt")

    r = bisect_row(stable, EdgeSpec("initial_tilt_deg", 1.0, 30.0, 0.05), 0, 0.83)
    assert r.bracket == "ok" and r.lo is not None and r.hi is not None and r.edge is not None
    assert r.lo <= 12.34 < r.hi and r.hi - r.lo <= 0.05 and abs(r.edge - 12.34) <= 0.025
    assert r.evaluations == len(calls) == 2 + math.ceil(math.log2(29.0 / 0.05))
    assert r.hi_fault == "tilt"
    down = bisect_row(lambda v: (v >= -0.3, None), EdgeSpec("inertia_error", 0.0, -1.0, 0.01),
                      1, 0.0)
    assert down.edge is not None and abs(down.edge + 0.3) <= 0.005


def test_bisection_reports_a_bracket_that_does_not_hold() -> None:
    """Unstable at A, or stable at B: no edge invented, the reason said."""
    from gpcd.tools.edge import EdgeSpec, bisect_row

    spec = EdgeSpec("initial_tilt_deg", 1.0, 30.0, 0.05)
    a = bisect_row(lambda v: (False, "tilt"), spec, 0, 0.0)
    assert (a.edge, a.lo, a.hi, a.bracket, a.evaluations) == (None, None, None,
                                                              "unstable at A", 1)
    b = bisect_row(lambda v: (True, None), spec, 0, 0.0)
    assert (b.edge, b.bracket, b.evaluations) == (None, "stable at B", 2)


def test_the_edge_command_bisects_a_real_run_per_row(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The paper's controller at 0.83 N m: the edge is near 12.6° (the old 2.6° grid read 10.5°),
    below the static bound asin(0.83 / m̄l g) = 14.2°; at 0.03 N m (bound 0.5°) A is not stable."""
    out = tmp_path / "edge.csv"
    status = main(["sweep", "--edge", "initial_tilt_deg=1:30", "--tol", "0.1",
                   "--y", "torque_limit_nm=0.83,0.03", "--duration", "6", "--workers", "2",
                   "--out", str(out), "--json", "--quiet"])
    assert status == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    first, weak = rows
    assert first["y"] == 0.83 and first["bracket"] == "ok"
    assert first["hi"] - first["lo"] <= 0.1 and 11.5 < first["edge"] < 14.2
    assert weak["bracket"] == "unstable at A" and weak["edge"] is None
    lines = out.read_text().splitlines()
    assert lines[0] == "torque_limit_nm,edge,lo,hi,evaluations,bracket,hi_fault"
    assert len(lines) == 3


@pytest.mark.parametrize("argv", [
    ["--y", "horizon=20,40"],                                   # neither --x nor --edge
    ["--x", "lambda=1,2", "--edge", "initial_tilt_deg=1:30", "--tol", "1", "--y", "horizon=40"],
    ["--edge", "initial_tilt_deg=1:30", "--y", "horizon=40"],   # no --tol
    ["--edge", "initial_tilt_deg=1:30", "--tol", "40", "--y", "horizon=40"],
    ["--edge", "horizon=10:40", "--tol", "1", "--y", "lambda=40"],
    ["--edge", "initial_tilt_deg=1", "--tol", "1", "--y", "horizon=40"],
    ["--edge", "initial_tilt_deg=1:30", "--tol", "1", "--y", "initial_tilt_deg=1,2"],
])
def test_the_edge_command_refuses_bad_arguments(argv: list[str],
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", *argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gpcd" in err


def test_run_edges_on_a_thread_executor_keeps_the_row_order() -> None:
    """Rows come back in the y order whatever finishes first; each bisected in the real sim."""
    from gpcd.tools.edge import EdgeSpec, run_edges

    with ThreadPoolExecutor(max_workers=2) as pool:
        r = run_edges("{}", "t", EdgeSpec("initial_tilt_deg", 1.0, 30.0, 0.5),
                      Axis("torque_limit_nm", (1.0, 0.83)), 5.0, executor=pool)
    assert [row.y for row in r.rows] == [1.0, 0.83]
    e1, e2 = (row.edge for row in r.rows)
    assert e1 is not None and e2 is not None and 11.0 < e2 < e1 < 17.2  # asin(1 / m̄l g)
