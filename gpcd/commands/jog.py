"""``gpcd jog``: a small torque pulse, the pendulum held, to check the encoder's and the motor's
sign against the model (:mod:`gpcd.tools.jog`): the command's arguments, prompt and report.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict

from gpcd.cli import UsageError, add_common, config_of, positive_float, print_json
from gpcd.errors import EXIT_FAILURE, EXIT_OK
from gpcd.tools.jog import NOT_HELD, Verdict, jog


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("jog", help="a small torque pulse, pendulum held, to check the encoder "
                       "and motor signs")
    add_common(p)
    p.add_argument("--torque-nm", type=positive_float, default=0.05, metavar="NM",
                   help="the pulse's torque (default 0.05 N m)")
    p.add_argument("--pulse-s", type=positive_float, default=0.2, metavar="S",
                   help="the pulse's length, and the braking pulse's (default 0.2 s)")
    p.add_argument("--yes", action="store_true",
                   help="the pendulum is held: do not ask")
    p.epilog = ("A body that moves without the pulse (drifts, falls) is 'not held': no sign "
                "advice, exit 1.")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    limit = config.motor.torque_limit_nm
    if args.torque_nm > 0.5 * limit:
        raise UsageError(f"gpcd jog: --torque-nm {args.torque_nm:g} is above half the torque "
                         f"limit ({limit:g} N m)")
    if args.pulse_s > 2.0:
        raise UsageError("gpcd jog: --pulse-s must be at most 2 s")
    if not args.yes:
        if not sys.stdin.isatty():
            raise UsageError("gpcd jog: hold the pendulum, then confirm with --yes "
                             "(stdin is not a terminal)")
        try:
            answer = input("Hold the pendulum (lightly, near upright), then press Enter "
                           "(n aborts): ")
        except EOFError:
            answer = "n"
        if answer.strip().lower() not in ("", "y", "yes"):
            print("gpcd jog: aborted, the motor was not driven", file=sys.stderr)
            return EXIT_FAILURE
    verdict = jog(config, args.torque_nm, args.pulse_s)  # a JogFailure is exit 1
    if args.json:
        print_json({"torque_nm": args.torque_nm, "pulse_s": args.pulse_s, **asdict(verdict)})
    else:
        print(describe(verdict, args.torque_nm, args.pulse_s))
    if not verdict.held:
        print(f"gpcd jog: {NOT_HELD}", file=sys.stderr)
        return EXIT_FAILURE
    if not verdict.ok:
        print(f"gpcd jog: encoder.sign {verdict.encoder_sign}, motor.sign "
              f"{verdict.motor_sign}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def describe(v: Verdict, torque_nm: float, pulse_s: float) -> str:
    body = "none seen" if v.body_deflection_deg is None else f"{v.body_deflection_deg:+.3f} deg"
    if not v.held:
        return "\n".join([f"jog: {torque_nm:+.3f} N m for {pulse_s:.2f} s: the body moved "
                          "without the pulse, no sign advice", *(f"  - {a}" for a in v.advice)])
    lines = [
        f"jog: {torque_nm:+.3f} N m for {pulse_s:.2f} s, then {-torque_nm:+.3f} N m to stop "
        "the wheel",
        f"  wheel acceleration {v.wheel_accel_rad_s2:+.1f} rad/s^2 (model "
        f"{v.expected_accel_rad_s2:+.1f}: ratio {v.accel_ratio:+.2f})",
        f"  body reaction      {body} (model: against the torque)",
        f"  encoder.sign       {v.encoder_sign}",
        f"  motor.sign         {v.motor_sign}",
    ]
    lines += [f"  - {a}" for a in v.advice]
    return "\n".join(lines)
