"""``gpcd plot RUN.csv [RUN2.csv ...] -o fig.png``: the panels of the paper's Fig. 7, runs
overlaid as in Fig. 8 (needs the ``plot`` extra)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gpcd.cli import add_common, config_of
from gpcd.errors import EXIT_OK, RuntimeFailure, UsageError

FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp")
"""The figure formats of matplotlib's Agg backend, by the output's suffix."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("plot", help="plot telemetry CSVs as the paper's Fig. 7 / 8")
    p.add_argument("runs", nargs="+", metavar="RUN.csv")
    p.add_argument("-o", "--output", required=True, metavar="FIG",
                   help=f"the figure; its suffix names the format ({', '.join(FORMATS)})")
    p.add_argument("--label", action="append", metavar="TEXT",
                   help="legend label per run, in order (default: file names)")
    p.add_argument("--title", help="figure title")
    add_common(p, json_flag=False)
    p.description = ("The runs' config (--config) gives the +/- motor.voltage_limit marked on "
                     "the voltage panel.")
    p.set_defaults(func=main)


def check_output(output: str, runs: list[str], option: str = "gpcd plot: -o") -> None:
    """Refuse an output whose suffix is no figure format, or that names one of the runs;
    ``option`` names it in the message."""
    suffix = Path(output).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        what = f"format {suffix!r}" if suffix else "no format suffix"
        hint = " (a CSV is not a figure)" if suffix == "csv" else ""
        raise UsageError(f"{option} {output}: {what}{hint}; supported: {', '.join(FORMATS)}")
    target = Path(output).resolve()
    if any(Path(r).resolve() == target for r in runs):
        raise UsageError(f"gpcd plot: -o {output} is one of the runs")


def main(args: argparse.Namespace) -> int:
    check_output(args.output, args.runs)  # before matplotlib, which takes a second to load
    voltage_limit = config_of(args).motor.voltage_limit
    try:
        from gpcd.tools import plot
    except ImportError:
        raise RuntimeFailure("gpcd plot needs matplotlib: pip install 'gpcd[plot]'") from None
    plot.plot_runs(args.runs, args.output, labels=args.label, title=args.title,
                   voltage_limit=voltage_limit)
    return EXIT_OK
