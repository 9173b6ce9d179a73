"""``gpcd simulate [--duration S] [--out run.csv] [--json]``: lockstep on a virtual clock."""

from __future__ import annotations

import argparse
import sys
import time

from gpcd.cli import add_common, config_of, positive_float, print_json
from gpcd.errors import EXIT_OK
from gpcd.tools import simulate

PROGRESS_AFTER_S = 2.0
"""Wall-clock seconds before a run shows its progress on stderr (a shorter one shows none)."""
PROGRESS_EVERY_S = (1.0, 30.0)
"""Seconds between progress lines: on a terminal (rewritten in place), and to a file or pipe."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("simulate", help="simulate the closed loop on the nonlinear plant")
    add_common(p)
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="simulated seconds (default: the config's sim.duration_s, 10)")
    p.add_argument("--out", metavar="CSV", help="write the telemetry of every cycle, as the run "
                   "goes (the folder must exist)")
    p.description = ("Memory does not grow with --duration: the summary is computed as the run "
                     "goes and --out rows are written as they are produced. A run longer than "
                     f"{PROGRESS_AFTER_S:g} s of wall-clock shows its progress on stderr.")
    p.set_defaults(func=main)


class ProgressLine:
    """A progress line on stderr, first after :data:`PROGRESS_AFTER_S`, then at intervals."""

    def __init__(self, duration_s: float) -> None:
        self.duration_s = duration_s
        self.tty = sys.stderr.isatty()
        self.every_s = PROGRESS_EVERY_S[0] if self.tty else PROGRESS_EVERY_S[1]
        self.start = time.monotonic()
        self.next = self.start + PROGRESS_AFTER_S
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.every_s
        self.shown = True
        simulated_s = done * self.duration_s / total
        line = (f"gpcd simulate: {100.0 * done / total:5.1f} % ({simulated_s:.0f} of "
                f"{self.duration_s:g} s simulated, {now - self.start:.0f} s)")
        sys.stderr.write(f"\r{line}" if self.tty else f"{line}\n")
        sys.stderr.flush()

    def end(self) -> None:
        if self.shown and self.tty:
            sys.stderr.write("\n")


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    duration = args.duration if args.duration is not None else config.sim.duration_s
    progress = ProgressLine(duration)
    try:
        result = simulate.run(config, duration, args.out, keep_columns=False,
                              progress=progress)
    finally:
        progress.end()
    if args.json:
        print_json(result.summary.to_json())
    else:
        print(simulate.describe(result.summary))
    return EXIT_OK
