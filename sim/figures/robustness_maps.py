"""README robustness maps: the paper's GPC beside the LQR baseline, each point a nonlinear run.

    python -m sim.figures.robustness_maps [--points 20] [--duration 8] [--workers N]

writes ``sim/figures/map-inertia-tilt.png`` (ΔI of eq 14 × initial tilt) and
``sim/figures/map-torque-tilt.png`` (torque limit × initial tilt, with the static bound
asin(τ_max / m̄l g)) with the paper's ideal sensors and 2.5 N m, and
``sim/figures/map-realistic-inertia-tilt.png`` (ΔI × tilt with realistic sensors and the 30 A
drive, 0.828 N m), and prints the stable counts. The same maps come one at a time from
``gpcd sweep --x initial_tilt_deg=0:50:20 --y inertia_error=-0.5:1.5:20 --png map.png``, with
``--config`` a file holding ``controller: {kind: lqr}`` for the baseline.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gpcd.tools.sweep import Axis, SweepResult, parse_axis, plot_maps, run_sweep

FIGURES = Path(__file__).resolve().parent
CONTROLLERS = {"GPC (paper, N = 40)": "controller: {kind: gpc}\n",
               "LQR baseline (same weights)": "controller: {kind: lqr}\n"}
REALISTIC = ("motor: {torque_per_volt: 0.0828, voltage_limit: 10.0}\n"
             "sim: {sensors: realistic, seed: 1}\n")


def _grid(name: str, lo: float, hi: float, n: int) -> Axis:
    """The grid ``gpcd sweep --x NAME=LO:HI:N`` builds, so both give the same map."""
    return parse_axis(f"{name}={lo}:{hi}:{n}")


def _maps(x: Axis, y: Axis, duration_s: float, workers: int | None,
          extra: str = "") -> list[SweepResult]:
    results = []
    for title, controller in CONTROLLERS.items():
        text = controller + extra
        def progress(done: int, total: int, title: str = title) -> None:
            sys.stderr.write(f"\r{title}: {done}/{total}")
            if done == total:
                sys.stderr.write("\n")
        results.append(run_sweep(text, "<robustness_maps>", x, y, duration_s, workers=workers,
                                 progress=progress))
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=20, help="grid points per axis (default 20)")
    p.add_argument("--duration", type=float, default=8.0, help="seconds per point (default 8)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    args = p.parse_args(argv)
    FIGURES.mkdir(exist_ok=True)
    n = args.points
    tilt = _grid("initial_tilt_deg", 0.0, 50.0, n)
    inertia = _grid("inertia_error", -0.5, 1.5, n)
    jobs = [("map-inertia-tilt.png", tilt, inertia, "", "ideal sensors, 2.5 N m"),
            ("map-torque-tilt.png", tilt, _grid("torque_limit_nm", 0.25, 3.0, n), "",
             "ideal sensors"),
            ("map-realistic-inertia-tilt.png", _grid("initial_tilt_deg", 0.0, 15.0, n), inertia,
             REALISTIC, "realistic sensors, 30 A drive (0.828 N m)")]
    for name, x, y, extra, what in jobs:
        results = _maps(x, y, args.duration, args.workers, extra)
        plot_maps(results, list(CONTROLLERS), FIGURES / name,
                  suptitle=f"{y.name} × {x.name}, {what}, {args.duration:g} s per point")
        for title, r in zip(CONTROLLERS, results):
            print(f"{name}: {title}: {int(r.stable_grid().sum())}/{len(r.points)} stable")
    return 0


if __name__ == "__main__":
    sys.exit(main())
