"""``gpcd plot RUN.csv [RUN2.csv ...] -o fig.png``: the panels of the paper's Fig. 7, runs
overlaid as in Fig. 8 (needs the ``plot`` extra)."""

from __future__ import annotations

import argparse

from gpcd.cli import EXIT_OK, RuntimeFailure


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("plot", help="plot telemetry CSVs as the paper's Fig. 7 / 8")
    p.add_argument("runs", nargs="+", metavar="RUN.csv")
    p.add_argument("-o", "--output", required=True, metavar="PNG")
    p.add_argument("--label", action="append", metavar="TEXT",
                   help="legend label per run, in order (default: file names)")
    p.add_argument("--title", help="figure title")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        from gpcd import plot
    except ImportError:
        raise RuntimeFailure("gpcd plot needs matplotlib: pip install 'gpcd[plot]'") from None
    plot.plot_runs(args.runs, args.output, labels=args.label, title=args.title)
    return EXIT_OK
