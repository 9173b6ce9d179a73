"""``gpcd bench [--period P] [--duration S] [--json]``: the project's cyclictest."""

from __future__ import annotations

import argparse
from typing import Any

from gpcd import bench
from gpcd.cli import EXIT_OK, add_common, config_of, positive_float, print_json


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("bench", help="measure whether this computer holds the control rate")
    add_common(p)
    p.add_argument("--period", type=positive_float, metavar="P",
                   help="control period [s] (default: the config's)")
    p.add_argument("--duration", type=positive_float, default=10.0, metavar="S",
                   help="seconds of bare and full loop in all (default 10)")
    p.set_defaults(func=main)


def _line(name: str, part: dict[str, Any]) -> str:
    lat = part["wake_latency_us"]
    return (f"{name:<7} wake latency p50 {lat['p50']:>7} us  p99 {lat['p99']:>7} us  "
            f"max {lat['max']:>8} us  late {100 * part['late_share']:.2f} %  "
            f"({part['cycles']} cycles)")


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    period = args.period if args.period is not None else config.controller.period_s
    result = bench.run(config, period, args.duration)
    if args.json:
        print_json(result)
        return EXIT_OK
    print(f"period {result['period_s']:g} s (horizon {result['horizon']}), "
          f"late = wake latency > {result['late_threshold_us']:g} us")
    print(_line("bare", result["bare"]))
    print(_line("daemon", result["daemon"]))
    work = result["daemon"]["work_us"]
    print(f"daemon  work p50 {work['p50']} us  p99 {work['p99']} us  max {work['max']} us, "
          f"{result['daemon']['overruns']} overruns")
    step = result["step_us"]
    print(f"controller step alone: p50 {step['p50']} us, p99 {step['p99']} us per call")
    for warning in result["realtime"]["warnings"]:
        print(f"warning: {warning}")
    return EXIT_OK
