"""README estimator table: each estimator at rest with realistic sensor noise.

    python -m sim.figures.estimator_table [--seeds 3] [--duration 20] [--figure]

For ``difference``, ``filtered`` and ``kalman`` (their config defaults), under the paper's GPC and
the LQR baseline, simulates the pendulum from upright with ``sim.sensors: realistic`` (the
``sim.sensor_model`` defaults: 100 Hz inclinometer, 0.05° noise, 0.01° resolution, 30 Hz lag,
5 ms latency; 2000-count encoder at 1 kHz; a 30 A drive, 0.828 N m, the controller clamped to the
same) and prints a markdown table of RMS θ1 (true), RMS θ̇1 error against the true state and RMS u,
after a 2 s settle, averaged over seeds. ``--figure`` also writes ``sim/figures/estimators.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gpcd.config import parse
from gpcd.tools import simulate

FIGURES = Path(__file__).resolve().parent
ESTIMATORS = ("difference", "filtered", "kalman")
CONFIG = """
controller: {kind: %s}
estimator: {kind: %s}
motor: {torque_per_volt: 0.0828, voltage_limit: 10.0}
sim: {initial_tilt_deg: 0, sensors: realistic, seed: %d}
"""
SETTLE_S = 2.0


def measure(controller: str, estimator: str, seed: int, duration_s: float
            ) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """RMS θ1 [deg], RMS θ̇1 error [rad/s], RMS u [N m] of one seeded run, and its columns."""
    run = simulate.run(parse(CONFIG % (controller, estimator, seed), "<estimator_table>"),
                       duration_s)
    c = run.columns
    rest = c["t"] >= SETTLE_S
    return {"fault": 0.0 if run.summary.fault is None else 1.0,
            "theta1_deg": float(np.degrees(np.sqrt(np.mean(c["theta1_true"][rest] ** 2)))),
            "rate_error": float(np.sqrt(np.mean((c["theta1_dot"] - c["theta1_dot_true"])[rest]
                                                ** 2))),
            "u_nm": float(np.sqrt(np.mean(c["u"][rest] ** 2)))}, c


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--figure", action="store_true")
    args = p.parse_args(argv)
    print("| controller | estimator | RMS θ1 [°] | RMS θ̇1 error [rad/s] | RMS u [N·m] | falls |")
    print("|---|---|---|---|---|---|")
    traces = {}
    for controller in ("gpc", "lqr"):
        for est in ESTIMATORS:
            rows = []
            for seed in range(args.seeds):
                m, c = measure(controller, est, seed, args.duration)
                rows.append(m)
                if controller == "gpc" and seed == 0:
                    traces[est] = c
            mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            print(f"| {controller} | {est} | {mean['theta1_deg']:.4f} | {mean['rate_error']:.4f}"
                  f" | {mean['u_nm']:.4f} | {int(mean['fault'] * args.seeds)}/{args.seeds} |")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        FIGURES.mkdir(exist_ok=True)
        fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, constrained_layout=True)
        window = None
        for est, c in traces.items():
            window = (c["t"] >= 5.0) & (c["t"] < 6.0)
            axes[0].plot(c["t"][window], c["theta1_dot"][window], lw=1, label=est)
            axes[1].plot(c["t"][window], c["u"][window], lw=1, label=est)
        c = traces["difference"]
        if window is not None:
            axes[0].plot(c["t"][window], c["theta1_dot_true"][window], "k", lw=1.5,
                         label="true (difference run)")
        axes[0].set_ylabel("θ̇1 estimate [rad/s]")
        axes[1].set_ylabel("u [N m]")
        axes[1].set_xlabel("t [s]")
        axes[0].legend(ncol=4, fontsize=8)
        fig.suptitle("GPC at rest, realistic sensors (seed 0): estimates and commands")
        fig.savefig(FIGURES / "estimators.png", dpi=110)
        plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
