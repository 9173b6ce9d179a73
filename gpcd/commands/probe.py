"""``gpcd probe``: read the inclinometer and the encoder live, the motor untouched (not opened):
:mod:`gpcd.tools.probe` reads; this module parses and prints.

The first commissioning step: tilt the body towards its positive side (θ1 must rise) and turn
the wheel by hand in its positive direction (θ2 must rise); watch the sample rate and the bad
bytes. Exit status 1 when a sensor faulted or sent nothing valid.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from drivers.registry import Drivers
from gpcd.cli import add_common, config_of, positive_float, print_json
from gpcd.errors import EXIT_FAILURE, EXIT_OK
from gpcd.tools.probe import SensorStats, probe

PRINT_EVERY_S = 0.2
"""The live line's interval [s]."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("probe", help="read the sensors live; the motor is not touched")
    add_common(p)
    p.add_argument("--duration", type=positive_float, default=5.0, metavar="S",
                   help="seconds to read (default 5)")
    p.set_defaults(func=main)


def _line(t_s: float, stats: dict[str, SensorStats], drivers: Drivers) -> None:
    s1, s2 = stats["inclinometer"], stats["encoder"]
    travel = s2.last - s2.first  # an encoder's absolute count means nothing: its motion does
    print(f"t {t_s:6.2f} s  theta1 {math.degrees(s1.last):+8.3f} deg ({s1.samples} samples, "
          f"{drivers.inclinometer.bad_bytes} bad bytes)  theta2 {math.degrees(travel):+9.2f}"
          f" deg since start = {travel / (2 * math.pi):+7.3f} rev ({s2.samples} samples)",
          flush=True)


def main(args: argparse.Namespace) -> int:
    try:
        return _main(args)
    except BrokenPipeError:
        # The reader went away (``gpcd probe | head -1``): the sensors are closed, and what it
        # read was all it wanted. Stdout goes to /dev/null so the exit's flush stays quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


def _main(args: argparse.Namespace) -> int:
    config = config_of(args)
    stats = probe(config, args.duration, None if args.json else _line, PRINT_EVERY_S)
    if args.json:
        print_json({"duration_s": args.duration,
                    **{role: st.to_json(args.duration) for role, st in stats.items()}})
    else:
        for role, st in stats.items():
            j = st.to_json(args.duration)
            span = ("no valid sample" if st.samples == 0 else
                    f"{j['min_deg']:+.3f} .. {j['max_deg']:+.3f} deg")
            print(f"{role}: {st.samples} samples ({j['rate_hz']:.1f} Hz), {span}, "
                  f"counters {st.counters}" + (f", FAULT {st.fault}" if st.fault else ""))
    problems = [f"{role}: {st.fault or 'no valid sample'}" for role, st in stats.items()
                if st.fault or st.samples == 0]
    if problems:
        print(f"gpcd probe: {'; '.join(problems)}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK
