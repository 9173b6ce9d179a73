"""``gpcd simulate [--duration S] [--out run.csv] [--json]``: lockstep on a virtual clock."""

from __future__ import annotations

import argparse

from gpcd import simulate
from gpcd.cli import EXIT_OK, add_common, config_of, positive_float, print_json


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("simulate", help="simulate the closed loop on the nonlinear plant")
    add_common(p)
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="simulated seconds (default: the config's sim.duration_s, 10)")
    p.add_argument("--out", metavar="CSV", help="write the telemetry of every cycle")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    duration = args.duration if args.duration is not None else config.sim.duration_s
    result = simulate.run(config, duration, args.out)
    if args.json:
        print_json(result.summary.to_json())
    else:
        print(simulate.describe(result.summary))
    return EXIT_OK
