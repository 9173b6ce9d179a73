"""Benchmark (not a test): a 20 × 20 sweep on 1 worker against 2 (or ``--workers``).

    python -m sim.figures.sweep_benchmark [--points 20] [--duration 5] [--repeat 3] [--workers 2]

Runs ΔI × initial tilt with the default config on a process pool, alternating the worker counts
``--repeat`` times so a passing load on a shared machine hits both alike, and prints each wall
time, the best of each and the speed-up best(1) / best(N). The machine's load average is printed
before and after: the figure means little on a busy machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from gpcd.tools.sweep import Axis, run_sweep


def _axis(name: str, lo: float, hi: float, n: int) -> Axis:
    return Axis(name, tuple(lo + (hi - lo) * k / (n - 1) for k in range(n)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=20)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    x = _axis("initial_tilt_deg", 0.0, 50.0, args.points)
    y = _axis("inertia_error", -0.5, 1.5, args.points)
    print(f"load average before: {os.getloadavg()}")
    times: dict[int, list[float]] = {1: [], args.workers: []}
    reference = None
    for _ in range(args.repeat):
        for workers in (1, args.workers):
            start = time.perf_counter()
            result = run_sweep("{}", "<benchmark>", x, y, args.duration, workers=workers)
            times[workers].append(time.perf_counter() - start)
            stable = [pt.stable for pt in result.points]
            reference = stable if reference is None else reference
            assert stable == reference, "a sweep must not depend on its worker count"
            print(f"{workers} worker(s): {times[workers][-1]:.2f} s")
    best1, best_n = min(times[1]), min(times[args.workers])
    print(f"load average after: {os.getloadavg()}")
    print(f"{args.points}x{args.points} points, {args.duration:g} s each: best 1 worker "
          f"{best1:.2f} s, best {args.workers} workers {best_n:.2f} s, speed-up "
          f"{best1 / best_n:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
