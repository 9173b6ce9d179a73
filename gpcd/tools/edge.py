"""``gpcd sweep --edge NAME=A:B --tol T --y NAME=…``: the stable edge along one axis, bisected.

A grid reads an edge to within its step; bisection finds it to a tolerance. For each value of the
other axis (``--y``) the edge parameter is bisected over [A, B] — stable at A, not stable at B,
both checked first — until the stable and the unstable ends are within T; a row whose bracket
does not hold (A not stable, or B stable) reports which, and no edge. Rows run in parallel on the
sweep's executor (a process pool on all cores by default). Every evaluation of a row uses the
same noise seed (from ``sim.seed`` and the row's index), so noise does not move the edge between
two evaluations of one row. "Stable" is :class:`gpcd.tools.simulate.SimSummary`'s."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from gpcd.config import parse
from gpcd.tools.sweep import (
    INTEGERS,
    PARAMETERS,
    Axis,
    SweepError,
    _end_workers,
    init_worker,
    parse_axis,
    simulate_point,
    worker_config,
)


@dataclass(frozen=True)
class EdgeSpec:
    """Bisect ``name`` over [``a``, ``b``] (stable at a, not at b) to ``tol``."""

    name: str
    a: float
    b: float
    tol: float


def parse_edge(text: str, tol: float) -> EdgeSpec:
    """``NAME=A:B`` and a tolerance > 0 (in NAME's unit)."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or name not in PARAMETERS:
        raise SweepError(f"--edge {text!r}: want NAME=A:B, NAME one of {', '.join(PARAMETERS)}")
    if name in INTEGERS:
        raise SweepError(f"--edge {text!r}: {name} takes whole numbers; bisect a real parameter")
    try:
        a_text, b_text = spec.split(":")
        a, b = float(a_text), float(b_text)
    except ValueError:
        raise SweepError(f"--edge {text!r}: want NAME=A:B with two numbers") from None
    # Both ends go through the grid's own range checks.
    parse_axis(f"{name}={a!r},{b!r}")
    if a == b:
        raise SweepError(f"--edge {text!r}: A and B must differ")
    if not (math.isfinite(tol) and 0.0 < tol < abs(b - a)):
        raise SweepError(f"--tol {tol:g}: must be > 0 and below |B - A| = {abs(b - a):g}")
    return EdgeSpec(name, a, b, tol)


@dataclass(frozen=True)
class EdgeRow:
    """One row: ``lo`` the last stable value found, ``hi`` the first unstable one, ``edge``
    their midpoint (|hi − lo| ≤ tol); all None, with ``bracket`` saying why, when A is not
    stable or B is."""

    index: int
    y: float
    edge: float | None
    lo: float | None
    hi: float | None
    evaluations: int
    bracket: str
    """"ok", "unstable at A" or "stable at B"."""
    hi_fault: str | None
    """The fault at ``hi`` (None: up but not settled), or at B when the bracket fails there."""


def bisect_row(stable: Callable[[float], tuple[bool, str | None]], spec: EdgeSpec, index: int,
               y: float) -> EdgeRow:
    """Bisect with ``stable(value) → (stable, fault)``; checks both ends first."""
    ok_a, _ = stable(spec.a)
    if not ok_a:
        return EdgeRow(index, y, None, None, None, 1, "unstable at A", None)
    ok_b, fault_b = stable(spec.b)
    if ok_b:
        return EdgeRow(index, y, None, None, None, 2, "stable at B", fault_b)
    lo, hi, fault, n = spec.a, spec.b, fault_b, 2
    while abs(hi - lo) > spec.tol:
        mid = 0.5 * (lo + hi)
        ok, f = stable(mid)
        n += 1
        if ok:
            lo = mid
        else:
            hi, fault = mid, f
    return EdgeRow(index, y, 0.5 * (lo + hi), lo, hi, n, "ok", fault)


def edge_row(text: str, source: str, spec: EdgeSpec, y_name: str, duration_s: float,
             index: int, y: float, caller_pid: int = 0) -> EdgeRow:
    """One row in a worker (the parsed config kept per process, as the grid's chunks)."""
    base = worker_config(text, source, caller_pid)

    def stable(value: float) -> tuple[bool, str | None]:
        p = simulate_point(base, spec.name, y_name, duration_s, index, value, y)
        return p.stable, p.fault

    return bisect_row(stable, spec, index, y)


@dataclass
class EdgeResult:
    """The rows of an edge search, in the order of the y values."""

    spec: EdgeSpec
    y: Axis
    rows: list[EdgeRow]
    duration_s: float

    def summary(self) -> dict[str, Any]:
        return {"edge": {"name": self.spec.name, "a": self.spec.a, "b": self.spec.b,
                         "tol": self.spec.tol},
                "y": {"name": self.y.name, "values": list(self.y.values)},
                "duration_s": self.duration_s,
                "rows": [{k: v for k, v in asdict(r).items() if k != "index"}
                         for r in self.rows]}

    def write_csv(self, path: str | Path) -> None:
        names = [f.name for f in fields(EdgeRow) if f.name != "index"]
        with open(path, "w", newline="", encoding="ascii") as f:
            w = csv.writer(f)
            w.writerow([self.y.name if n == "y" else n for n in names])
            for r in self.rows:
                row = asdict(r)
                w.writerow(["" if row[n] is None else f"{row[n]:.9g}"
                            if isinstance(row[n], float) else row[n] for n in names])


def run_edges(text: str, source: str, spec: EdgeSpec, y: Axis, duration_s: float, *,
              executor: Executor | None = None, workers: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> EdgeResult:
    """Bisect the edge for every value of ``y``, a row per task on ``executor`` (default: a
    process pool of ``workers``, all cores)."""
    parse(text, source)  # a bad config is one error here, not one per worker
    if y.name == spec.name:
        raise SweepError("--edge and --y must name different parameters")
    own = executor is None
    n_workers = workers or os.cpu_count() or 1
    pool: Executor = (ProcessPoolExecutor(max_workers=min(n_workers, len(y.values)),
                                          initializer=init_worker, initargs=(os.getpid(),))
                      if own else executor)  # type: ignore[assignment]
    rows: list[EdgeRow | None] = [None] * len(y.values)
    try:
        futures: list[Future[EdgeRow]] = [
            pool.submit(edge_row, text, source, spec, y.name, duration_s, i, v, os.getpid())
            for i, v in enumerate(y.values)]
        for done, future in enumerate(as_completed(futures), 1):
            r = future.result()
            rows[r.index] = r
            if progress is not None:
                progress(done, len(futures))
    except KeyboardInterrupt:
        if own:  # the running rows are dropped: an edge half-bisected is no result
            _end_workers(pool)  # type: ignore[arg-type]
        raise
    finally:
        if own:
            pool.shutdown(cancel_futures=True)
    return EdgeResult(spec, y, [r for r in rows if r is not None], duration_s)
