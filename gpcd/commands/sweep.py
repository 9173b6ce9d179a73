"""``gpcd sweep --x NAME=A:B:N --y NAME=A:B:N``: a robustness map of the config, each grid point
a full nonlinear simulation (:mod:`gpcd.tools.sweep`), on all cores or on a Dask cluster."""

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
from gpcd.tools import sweep


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    names = ", ".join(sweep.PARAMETERS)
    p = sub.add_parser("sweep", help="robustness map over two parameters",
                       description=f"Parameters: {names}. Ctrl-C or SIGTERM ends the workers "
                       "and writes the points finished to --out (exit 130 or 143).")
    add_common(p)
    p.add_argument("--x", required=True, metavar="NAME=A:B:N", help="first axis (columns)")
    p.add_argument("--y", required=True, metavar="NAME=A:B:N", help="second axis (rows)")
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
    x, y = sweep.parse_axis(args.x), sweep.parse_axis(args.y)  # a SweepError is exit 2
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
    for row in summary["by_y"]:
        rng = row[f"{x.name}_range"]
        where = "none" if rng is None else f"{rng[0]:g} .. {rng[1]:g}"
        print(f"  {y.name} = {row[y.name]:<10g} stable {x.name}: {where}")
    return EXIT_OK
