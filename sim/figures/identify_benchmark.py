"""Benchmark of ``gpcd identify`` (issue 10) on simulated rigs whose true plant is not Table 1.

    python -m sim.figures.identify_benchmark [--seeds N] [--json]

For each seed a true plant is drawn with m̄l, I and i2 each 10–30 % off Table 1's (up or down),
given to the simulator as ``sim.plant`` and hidden from the fit, which starts from Table 1 and
sees only the telemetry CSV. Two cases:

* ``excited``: ``sim.sensors: realistic`` (its defaults: inclinometer noise 0.05°, 30 Hz filter,
  5 ms latency, 0.01° steps; a 2000-count encoder), a 0.828 N m drive with the torque clamp at the
  same value, ``controller.excitation`` 0.05 N m PRBS, 30 s from 2°.
* ``recovery``: ideal sensors, no excitation, one recovery from 10° (10 s). With the 0.828 N m
  clamp most of these plants, under Table 1's gain, fall from 10° (the clamp holds them only to
  ≈ 11°), so this case runs the default 2.5 N m drive; the seeds that do hold under 0.828 N m are
  reported apart (``recovery_0.828``).

Prints each seed's relative errors and writes ``sim/figures/identify-benchmark.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from gpcd.config import Config, parse
from gpcd.model import LumpedPlant, PlantParams
from gpcd.tools.identify import IdentifyError, identify
from gpcd.tools.simulate import run

FIGURES = Path(__file__).resolve().parent
DRIVE = "motor: {torque_per_volt: 0.0828, voltage_limit: 10}\n"
NAMES = ("mass_length", "inertia", "wheel_inertia")


def hidden_plant(seed: int) -> LumpedPlant:
    """Table 1's lumped plant, each parameter 10–30 % off, up or down, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    f = 1.0 + rng.uniform(0.10, 0.30, 3) * rng.choice([-1.0, 1.0], 3)
    p = PlantParams()
    return LumpedPlant(ml=float(p.ml * f[0]), inertia=float(p.inertia * f[1]),
                       i2=float(p.i2 * f[2]))


def case(name: str, truth: LumpedPlant, seed: int) -> tuple[str, str, float]:
    """(the config text, the drive's text, the duration [s]) of case ``name``."""
    plant = (f"plant: {{mass_length: {truth.ml!r}, inertia: {truth.inertia!r}, "
             f"wheel_inertia: {truth.i2!r}}}")
    if name == "excited":
        return (DRIVE + "controller: {excitation: {amplitude_nm: 0.05}}\n"
                f"sim: {{sensors: realistic, initial_tilt_deg: 2, seed: {seed}, {plant}}}\n",
                DRIVE, 30.0)
    drive = DRIVE if name == "recovery_0.828" else ""
    return drive + f"sim: {{sensors: ideal, initial_tilt_deg: 10, {plant}}}\n", drive, 10.0


def measure(name: str, seed: int, folder: Path) -> dict[str, object]:
    truth = hidden_plant(seed)
    text, drive, duration = case(name, truth, seed)
    config = parse(text, f"<{name} {seed}>")
    csv = folder / f"{name}-{seed}.csv"
    sim = run(config, duration, csv, keep_columns=False)
    row: dict[str, object] = {"case": name, "seed": seed, "fault": sim.summary.fault}
    if sim.summary.fault is not None:
        return row
    try:
        found = identify([csv], parse(drive, "<design>") if drive else Config())
    except IdentifyError as exc:
        row["refused"] = str(exc)
        return row
    est = (found.plant.ml, found.plant.inertia, found.plant.i2)
    true = (truth.ml, truth.inertia, truth.i2)
    row["error_percent"] = {n: 100.0 * (e / t - 1.0) for n, e, t in zip(NAMES, est, true)}
    row["ci95_percent"] = {n: 50.0 * (hi - lo) / e
                           for n, e, (lo, hi) in zip(NAMES, est, found.ci95.values())}
    row["inside_ci95"] = {n: bool(lo <= t <= hi)
                          for n, t, (lo, hi) in zip(NAMES, true, found.ci95.values())}
    row["fit_percent"] = found.fit_percent
    return row


def figure(rows: list[dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = [c for c in ("excited", "recovery", "recovery_0.828")
             if any(r["case"] == c and "error_percent" in r for r in rows)]
    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.6), squeeze=False)
    for ax, c in zip(axes[0], cases):
        done = [r for r in rows if r["case"] == c and "error_percent" in r]
        for k, n in enumerate(NAMES):
            errs = [abs(r["error_percent"][n]) for r in done]  # type: ignore[index]
            ax.scatter(np.full(len(errs), k) + np.linspace(-0.2, 0.2, len(errs)), errs, s=14)
        limit = 3.0 if c == "excited" else 1.0
        ax.axhline(limit, color="k", ls="--", lw=0.8)
        ax.set_xticks(range(3), ["m̄l", "I", "i2"])
        ax.set_yscale("log")
        ax.set_title(f"{c}: {len(done)} rigs")
        ax.set_ylabel("|error| [%]")
    fig.suptitle("gpcd identify on plants 10–30 % off Table 1 (dashed: the target)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--cases", default="excited,recovery,recovery_0.828")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for name in args.cases.split(","):
            for seed in range(1, args.seeds + 1):
                row = measure(name, seed, Path(folder))
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    for name in args.cases.split(","):
        done = [r for r in rows if r["case"] == name and "error_percent" in r]
        if not done:
            print(f"{name}: no rig identified")
            continue
        worst = {n: max(abs(r["error_percent"][n]) for r in done)  # type: ignore[index]
                 for n in NAMES}
        mean = {n: float(np.mean([abs(r["error_percent"][n]) for r in done]))  # type: ignore[index]
                for n in NAMES}
        skipped = len([r for r in rows if r["case"] == name]) - len(done)
        print(f"{name}: {len(done)} rigs ({skipped} fell or refused); |error| mean / worst [%]: "
              + ", ".join(f"{n} {mean[n]:.3f} / {worst[n]:.3f}" for n in NAMES))
    figure(rows, FIGURES / "identify-benchmark.png")
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
