"""``gpcd bench [--period P] [--duration S] [--json]``: the cyclictest, and its verdict."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from gpcd.cli import add_common, config_of, positive_float, print_json
from gpcd.errors import EXIT_FAILURE, EXIT_OK, UsageError
from gpcd.tools import bench


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a share in [0, 1], not {text}")
    return value


def _count(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, not {text}")
    return int(text)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "bench", help="measure whether this computer holds the control rate",
        description="Exit 0 when the daemon loop holds the rate: at most --max-late-share of "
        f"its cycles late (woken more than T/10 after the deadline; default "
        f"{100 * bench.MAX_LATE_SHARE:g} %) and at most --max-overruns overruns (default "
        f"{bench.MAX_OVERRUNS}); exit 1 when it does not. Progress goes to stderr.")
    add_common(p)
    p.add_argument("--period", type=positive_float, metavar="P",
                   help="control period [s] (default: the config's), "
                   f"{bench.PERIOD_RANGE_S[0]:g} to {bench.PERIOD_RANGE_S[1]:g}")
    p.add_argument("--duration", type=positive_float, default=10.0, metavar="S",
                   help="seconds of bare and full loop in all (default 10, at most "
                   f"{bench.MAX_DURATION_S:g})")
    p.add_argument("--max-late-share", type=_share, default=bench.MAX_LATE_SHARE,
                   metavar="F", help="the verdict's bound on late cycles, a share "
                   f"(default {bench.MAX_LATE_SHARE:g})")
    p.add_argument("--max-overruns", type=_count, default=bench.MAX_OVERRUNS, metavar="N",
                   help=f"the verdict's bound on overruns (default {bench.MAX_OVERRUNS})")
    p.set_defaults(func=main)


def _line(name: str, part: dict[str, Any]) -> str:
    lat = part["wake_latency_us"]
    return (f"{name:<7} wake latency p50 {lat['p50']:>7} us  p99 {lat['p99']:>7} us  "
            f"max {lat['max']:>8} us  late {100 * part['late_share']:.2f} %  "
            f"({part['cycles']} cycles)")


class _Progress:
    """Blocks done on stderr: rewritten in place on a terminal, a line a quarter otherwise."""

    def __init__(self, duration_s: float) -> None:
        self.duration_s = duration_s
        self.tty = sys.stderr.isatty()
        self.quarter = 0

    def __call__(self, done: int, total: int) -> None:
        line = f"gpcd bench: {done * self.duration_s / total:.1f} of {self.duration_s:g} s"
        if self.tty:
            sys.stderr.write(f"\r{line}" + ("\n" if done == total else ""))
        elif done == total or 4 * done >= (self.quarter + 1) * total:
            self.quarter = 4 * done // total
            sys.stderr.write(f"{line}\n")
        sys.stderr.flush()


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    period = args.period if args.period is not None else config.controller.period_s
    low, high = bench.PERIOD_RANGE_S
    if not low <= period <= high:
        raise UsageError(f"gpcd bench: a period of {period:g} s is outside [{low:g}, {high:g}] s"
                         + ("" if args.period is not None else " (give --period)"))
    if args.duration > bench.MAX_DURATION_S:
        raise UsageError(f"gpcd bench: --duration is at most {bench.MAX_DURATION_S:g} s")
    result = bench.run(config, period, args.duration, progress=_Progress(args.duration))
    result["verdict"] = v = bench.verdict(result, args.max_late_share, args.max_overruns)
    status = EXIT_OK if v["holds_rate"] else EXIT_FAILURE
    if args.json:
        print_json(result)
    else:
        print(f"period {result['period_s']:g} s (horizon {result['horizon']}), "
              f"late = wake latency > {result['late_threshold_us']:g} us")
        print(_line("bare", result["bare"]))
        print(_line("daemon", result["daemon"]))
        work = result["daemon"]["work_us"]
        print(f"daemon  work p50 {work['p50']} us  p99 {work['p99']} us  max {work['max']} us, "
              f"{result['daemon']['overruns']} overruns")
        step = result["step_us"]
        print(f"controller step alone: p50 {step['p50']} us, p99 {step['p99']} us per call "
              f"(replaying {step['replayed_cycles']} cycles of the simulation)")
        sim = result["sim"]
        faults = f", faults: {'; '.join(sim['faults'])}" if sim["faults"] else ""
        print(f"timed on the config's simulation: from {sim['initial_tilt_deg']:g} deg, "
              f"{sim['disturbances']} disturbances, restarted {sim['restarts']} times (at "
              f"sim.duration_s = {sim['duration_s']:g} s or a fault){faults}")
        if "qp_solves" in sim:
            print(f"cgpc: the QP ran in {sim['qp_solves']} of the {result['daemon']['cycles']} "
                  f"timed cycles (a bound active), {sim['qp_fallbacks']} fell back to the "
                  "clamped gpc law")
        for warning in result["realtime"]["warnings"]:
            print(f"warning: {warning}")
        if v["holds_rate"]:
            print(f"verdict: holds the {period:g} s rate (late <= "
                  f"{100 * v['max_late_share']:g} %, overruns <= {v['max_overruns']})")
        else:
            print(f"verdict: does NOT hold the {period:g} s rate: {'; '.join(v['reasons'])}")
    if not v["holds_rate"]:
        print(f"gpcd bench: the rate is not held: {'; '.join(v['reasons'])}", file=sys.stderr)
    return status
