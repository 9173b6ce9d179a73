"""``gpcd sweep --x NAME=A:B:N --y NAME=A:B:N``: a robustness map of the config, each grid point
a full nonlinear simulation (:mod:`gpcd.tools.sweep`), on all cores or on a Dask cluster;
``gpcd sweep --edge NAME=A:B --tol T --y NAME=A:B:N``: the stable edge along NAME, bisected for
each y value (:mod:`gpcd.tools.edge`)."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from contextlib import ExitStack
from importlib import resources
from pathlib import Path
from types import FrameType

from gpcd.cli import add_common, config_of, positive_float, print_json
from gpcd.commands.plot import check_output
from gpcd.config import DEFAULT_CONFIG
from gpcd.errors import EXIT_OK, RuntimeFailure, UsageError
from gpcd.tools import edge, sweep


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    names = ", ".join(sweep.PARAMETERS)
    p = sub.add_parser("sweep", help="robustness map over two parameters",
                       description=f"Parameters: {names}. Ctrl-C or SIGTERM ends the workers "
                       "and writes the points finished to --out (exit 130 or 143).")
    add_common(p)
    p.add_argument("--x", metavar="NAME=A:B:N", help="first axis (columns) of a grid")
    p.add_argument("--y", required=True, metavar="NAME=A:B:N", help="second axis (rows)")
    p.add_argument("--edge", metavar="NAME=A:B", help="instead of --x: bisect the stable edge "
                   "along NAME for each --y value, stable at A and not at B (both checked)")
    p.add_argument("--tol", type=positive_float, metavar="T",
                   help="--edge's tolerance, in NAME's unit (required with --edge)")
    p.add_argument("--duration", type=positive_float, default=5.0, metavar="S",
                   help="simulated seconds per point (default 5)")
    p.add_argument("--workers", type=int, metavar="N", help="processes (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="run on a Dask distributed scheduler (needs the dask extra)")
    p.add_argument("--out", metavar="CSV", help="write every point")
    p.add_argument("--png", metavar="PNG", help="write the heat map (needs the plot extra)")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.set_defaults(func=main)


def _progress(start: float) -> object:
    def show(done: int, total: int) -> None:
        rate = done / max(time.perf_counter() - start, 1e-9)
        sys.stderr.write(f"\rsweep {done}/{total} points, {rate:.1f}/s")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return show


def main(args: argparse.Namespace) -> int:
    with ExitStack() as stack:  # the Dask client, closed once the sweep is over
        return _main(args, stack)


def _main(args: argparse.Namespace, stack: ExitStack) -> int:
    config = config_of(args)  # checked here, so a bad file is one line before any worker starts
    if args.config is None:
        text = resources.files("gpcd.configs").joinpath(DEFAULT_CONFIG).read_text("utf-8")
    else:
        text = Path(args.config).read_text("utf-8")
    if args.workers is not None and args.workers < 1:
        raise UsageError("gpcd sweep: --workers must be >= 1")
    if (args.x is None) == (args.edge is None):
        raise UsageError("gpcd sweep: give either --x (a grid) or --edge (a bisection)")
    if (args.tol is None) != (args.edge is None):
        raise UsageError("gpcd sweep: --tol goes with --edge, and --edge needs it")
    if args.edge is not None and args.png is not None:
        raise UsageError("gpcd sweep: --png draws a grid, not an --edge search")
    spec = None if args.edge is None else edge.parse_edge(args.edge, args.tol)
    x = None if args.x is None else sweep.parse_axis(args.x)  # a SweepError is exit 2
    y = sweep.parse_axis(args.y)
    progress = None if args.quiet else _progress(time.perf_counter())
    executor = stack.enter_context(sweep.dask_executor(args.dask))  # SweepUnavailable: exit 1
    # The outputs are checked before the sweep runs, not found wrong after it.
    for option, path in (("--out", args.out), ("--png", args.png)):
        if path is not None and not Path(path).resolve().parent.is_dir():
            raise UsageError(f"gpcd sweep: {option} {path}: no such folder")
        if path is not None and Path(path).is_dir():
            raise UsageError(f"gpcd sweep: {option} {path}: is a folder")
    if args.png is not None:
        check_output(args.png, [], "gpcd sweep: --png")
    terminated: list[int] = []

    def on_sigterm(signum: int, frame: FrameType | None) -> None:
        terminated.append(signum)
        raise KeyboardInterrupt  # unwinds run_sweep, which ends its pool

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    if spec is not None:
        try:
            found = edge.run_edges(text, config.source, spec, y, args.duration,
                                   executor=executor, workers=args.workers,
                                   progress=progress)  # type: ignore[arg-type]
        except KeyboardInterrupt:
            print("gpcd sweep: interrupted; an edge search keeps no partial rows",
                  file=sys.stderr)
            return 128 + (terminated[0] if terminated else signal.SIGINT)
        finally:
            signal.signal(signal.SIGTERM, previous)
        return _report_edges(found, args)
    assert x is not None
    try:
        result = sweep.run_sweep(text, config.source, x, y, args.duration, executor=executor,
                                 workers=args.workers, progress=progress)  # type: ignore[arg-type]
    except sweep.SweepInterrupted as stop:
        if progress is not None:
            sys.stderr.write("\n")
        where = "none written (no --out)"
        if args.out:
            stop.result.write_csv(args.out)
            where = f"written to {args.out}"
        print(f"gpcd sweep: {stop}; the points finished are {where}", file=sys.stderr)
        return 128 + (terminated[0] if terminated else signal.SIGINT)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if args.out:
        result.write_csv(args.out)
    if args.png:
        try:
            title = f"{config.controller.kind} ({Path(config.source).name})"
            sweep.plot_maps([result], [title], args.png)
        except ImportError:
            raise RuntimeFailure("gpcd sweep --png needs matplotlib: pip install 'gpcd[plot]'"
                                 ) from None
    summary = result.summary()
    if args.json:
        print_json(summary)
        return EXIT_OK
    print(f"{summary['stable_points']}/{summary['points']} points stable "
          f"({x.name} x {y.name}, {args.duration:g} s each)")
    if summary["static_bound_deg"] is not None:
        print(f"static bound asin(tau_max / ml g) = {summary['static_bound_deg']:.2f} deg")
    print(f"stable {x.name} per {y.name}: the contiguous run through {x.name} = "
          f"{summary['x']['anchor']:g} (and the span of all stable points)")
    for row in summary["by_y"]:
        run, rng = row[f"{x.name}_interval"], row[f"{x.name}_range"]
        where = "none" if run is None else f"{run[0]:g} .. {run[1]:g}"
        holes = "" if row["all_stable_in_range"] else ", not all stable"
        span = ("" if rng is None or rng == run else
                f"  (stable points span {rng[0]:g} .. {rng[1]:g}{holes})")
        print(f"  {y.name} = {row[y.name]:<10g} {where}{span}")
    box = summary["stable_box"]
    if box is not None:
        print("stable box (every point inside stable): " + ", ".join(
            f"{name} {lo:g} .. {hi:g}" for name, (lo, hi) in box.items()))
    return EXIT_OK


def _report_edges(found: edge.EdgeResult, args: argparse.Namespace) -> int:
    if args.out:
        found.write_csv(args.out)
    if args.json:
        print_json(found.summary())
        return EXIT_OK
    s = found.spec
    print(f"stable edge of {s.name} over [{s.a:g}, {s.b:g}] to {s.tol:g}, "
          f"{found.duration_s:g} s per evaluation")
    for r in found.rows:
        what = (f"{r.edge:.4g} (stable {r.lo:.6g}, not {r.hi:.6g}: "
                f"{r.hi_fault or 'up, unsettled'})" if r.edge is not None
                else f"none: {r.bracket}")
        print(f"  {found.y.name} = {r.y:<10g} {what}  [{r.evaluations} runs]")
    return EXIT_OK
