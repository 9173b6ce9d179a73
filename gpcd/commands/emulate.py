"""``gpcd emulate``: the simulated pendulum behind a pty, a counter folder and an IIO DAC folder.

Prints (or writes, ``--write-config PATH``) a rig config pointing the real drivers at them, then
runs until SIGTERM / SIGINT or ``--duration``; ``gpcd start --config <that>`` drives the emulated
pendulum across a process boundary.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from types import FrameType

from gpcd.cli import EXIT_OK, RuntimeFailure, UsageError, add_common, config_of, positive_float
from sim.emulator import Emulator, EmulatorOptions, Push


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], not {text}")
    return value


def _push(text: str) -> Push:
    try:
        return Push.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _sign(text: str) -> int:
    if text not in ("1", "-1", "+1"):
        raise argparse.ArgumentTypeError(f"must be 1 or -1, not {text}")
    return int(text)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="emulate a rig (pty inclinometer, counter, IIO DAC) "
                       "for the real drivers")
    add_common(p, json_flag=False)
    p.add_argument("--dir", metavar="DIR", help="where to lay out the counter and DAC folders "
                   "(default: a new temporary folder, removed at exit)")
    p.add_argument("--write-config", metavar="PATH", help="write the rig config here instead "
                   "of printing it")
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds (default: until SIGTERM)")
    p.add_argument("--initial-tilt-deg", type=float, default=3.0, metavar="DEG",
                   help="the tilt the body is held at until the motor is commanded (default 3)")
    p.add_argument("--push", type=_push, action="append", default=[], metavar="T:NM[:S]",
                   help="a torque pulse on the body at T s of NM N m for S s (default 0.1)")
    p.add_argument("--line-noise", type=_probability, default=0.0, metavar="P",
                   help="probability per frame of random bytes before it")
    p.add_argument("--bad-checksums", type=_probability, default=0.0, metavar="P",
                   help="probability per frame of a corrupted checksum")
    p.add_argument("--hold-deg", type=float, metavar="DEG",
                   help="hold the body compliantly at DEG for good (for gpcd jog)")
    p.add_argument("--motor-sign", type=_sign, default=1, metavar="±1",
                   help="the wiring's true motor sign (-1: miswired, for commissioning tests)")
    p.add_argument("--encoder-sign", type=_sign, default=1, metavar="±1",
                   help="the wiring's true encoder sign")
    p.add_argument("--inertia-error", type=float, default=0.0, metavar="FRACTION",
                   help="the plant's inertia error (eq 14), e.g. 0.45")
    p.add_argument("--truth", metavar="CSV", help="write the true states every 10 ms")
    p.add_argument("--seed", type=int, default=0, help="seed of the line noise")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    if not -90.0 < args.initial_tilt_deg < 90.0:
        raise UsageError("gpcd emulate: --initial-tilt-deg must be within ±90")
    if args.inertia_error <= -1.0:
        raise UsageError("gpcd emulate: --inertia-error must be > -1")
    options = EmulatorOptions(initial_tilt_deg=args.initial_tilt_deg, pushes=tuple(args.push),
                              hold_deg=args.hold_deg, line_noise=args.line_noise,
                              bad_checksums=args.bad_checksums, motor_sign=args.motor_sign,
                              encoder_sign=args.encoder_sign, seed=args.seed,
                              inertia_error=args.inertia_error)
    folder = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="gpcd-emulate-")) / "rig"
    truth = None
    try:
        # Line-buffered: a reader of the file sees the plant within one row (10 ms).
        truth = open(args.truth, "w", encoding="utf-8", buffering=1) if args.truth else None
        emulator = Emulator(config, folder, options, truth=truth)
        emulator.open()
    except OSError as exc:
        raise RuntimeFailure(f"emulate: cannot lay out the rig: {exc}") from None
    stopping = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        text = emulator.rig_config()
        if args.write_config:
            # Written whole then renamed, so a reader polling for it never sees half.
            tmp = f"{args.write_config}.tmp{os.getpid()}"
            Path(tmp).write_text(text, encoding="utf-8")
            os.replace(tmp, args.write_config)
            print(f"gpcd emulate: rig at {folder}, inclinometer on {emulator.rig.port}, "  # type: ignore[union-attr]
                  f"config in {args.write_config}", flush=True)
        else:
            sys.stdout.write(text)
            sys.stdout.flush()
        end = None if args.duration is None else time.monotonic() + args.duration
        emulator.run(lambda: stopping or (end is not None and time.monotonic() >= end))
    finally:
        emulator.close()
        if truth is not None:
            truth.close()
        if not args.dir:
            try:
                folder.parent.rmdir()
            except OSError:
                pass
    return EXIT_OK
