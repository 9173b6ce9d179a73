"""``gpcd emulate``: the simulated pendulum behind a pty, a counter folder and an IIO DAC folder,
or (``--can``) behind a pty and a CANopen drive on python-can's ``udp_multicast`` bus.

Prints (or writes, ``--write-config PATH``) a rig config pointing the real drivers at them — the
``--config`` it was given with only ``drivers`` replaced and ``safety.arming: auto`` — then runs
until SIGTERM / SIGINT or ``--duration``; ``gpcd start --config <that>`` drives the emulated
pendulum across a process boundary.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from gpcd.cli import add_common, config_of, positive_float, print_json
from gpcd.errors import EXIT_OK, UsageError

if TYPE_CHECKING:
    from gpcd.config import Disturbance
    from sim.emulator import Emulator

CAN_GROUP = "239.74.163.2"
"""python-can's default IPv4 group for ``udp_multicast`` (sim.emulator.CAN_GROUP, not imported
so that ``--help`` does not load python-can)."""
CAN_PORT = 43113
"""python-can's default ``udp_multicast`` port (sim.emulator.CAN_PORT)."""
TRANSMISSION = {"sync": 1, "async": 255}
"""The PDO transmission types (CiA 301) of ``--tpdo`` and ``--rpdo``: at SYNC, on the event."""


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], not {text}")
    return value


def _push(text: str) -> Disturbance:
    from sim.disturbances import parse_push

    try:
        return parse_push(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _sign(text: str) -> int:
    if text not in ("1", "-1", "+1"):
        raise argparse.ArgumentTypeError(f"must be 1 or -1, not {text}")
    return int(text)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="emulate a rig (pty inclinometer, counter, IIO DAC or a "
                       "CANopen drive) for the real drivers")
    add_common(p)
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
    can_group = p.add_argument_group("CAN", "the encoder and motor as a CANopen drive on "
                                     "python-can's udp_multicast bus (needs msgpack: "
                                     "pip install 'gpcd[can]')")
    can_group.add_argument("--can", action="store_true", help="emulate the CAN drive instead of "
                           "the counter and the DAC")
    can_group.add_argument("--can-channel", default=CAN_GROUP, metavar="GROUP",
                           help=f"the multicast group (default {CAN_GROUP})")
    can_group.add_argument("--can-port", type=int, default=CAN_PORT, metavar="PORT",
                           help=f"the UDP port (default {CAN_PORT})")
    can_group.add_argument("--node-id", type=int, default=1, metavar="N",
                           help="the drive's node id, 1 to 127 (default 1)")
    can_group.add_argument("--tpdo", choices=sorted(TRANSMISSION), default="sync",
                           help="the position TPDO: sent at each SYNC (transmission type 1, "
                           "the default) or every 1 ms (type 255)")
    can_group.add_argument("--rpdo", choices=sorted(TRANSMISSION), default="sync",
                           help="the current RPDO: applied at the next SYNC (type 1, the "
                           "default) or at once (type 255)")
    p.set_defaults(func=main)


def _check(args: argparse.Namespace) -> None:
    """Refuse bad arguments before anything is laid out."""
    if not -90.0 < args.initial_tilt_deg < 90.0:
        raise UsageError("emulate: --initial-tilt-deg must be within ±90")
    if args.inertia_error <= -1.0:
        raise UsageError("emulate: --inertia-error must be > -1")
    if not 1 <= args.node_id <= 127:
        raise UsageError(f"emulate: --node-id must be 1 to 127, not {args.node_id}")
    if not 1 <= args.can_port <= 65535:
        raise UsageError(f"emulate: --can-port must be 1 to 65535, not {args.can_port}")
    for flag, path in (("--write-config", args.write_config), ("--truth", args.truth)):
        if path is not None and not Path(path).parent.is_dir():
            raise UsageError(f"emulate: {flag} {path}: no folder {Path(path).parent}")


def main(args: argparse.Namespace) -> int:
    _check(args)
    from sim.emulator import (
        EmulatorOptions,
        open_rig,
        source_mapping,
        udp_multicast_drive,
    )

    config = config_of(args)
    source = source_mapping(args.config)
    options = EmulatorOptions(initial_tilt_deg=args.initial_tilt_deg,
                              disturbances=tuple(args.push), hold_deg=args.hold_deg,
                              line_noise=args.line_noise, bad_checksums=args.bad_checksums,
                              motor_sign=args.motor_sign, encoder_sign=args.encoder_sign,
                              seed=args.seed, inertia_error=args.inertia_error)
    # a bus or a rig that cannot be laid out is a RigError: exit 1, one line
    drive = udp_multicast_drive(options, args.node_id, args.can_channel, args.can_port,
                                tpdo_type=TRANSMISSION[args.tpdo],
                                rpdo_type=TRANSMISSION[args.rpdo]) if args.can else None
    with open_rig(config, options, folder=Path(args.dir) if args.dir else None,
                  can_drive=drive, truth=Path(args.truth) if args.truth else None) as emulator:
        _serve(args, emulator, emulator.rig_config(source))
    return EXIT_OK


def _serve(args: argparse.Namespace, emulator: Emulator, text: str) -> None:
    """Publish the rig config ``text``, then run the emulator until a signal or --duration."""
    stopping = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.write_config:
        # Written whole then renamed, so a reader polling for it never sees half.
        tmp = f"{args.write_config}.tmp{os.getpid()}"
        Path(tmp).write_text(text, encoding="utf-8")
        os.replace(tmp, args.write_config)
    if args.json:
        print_json(_summary(args, emulator, None if args.write_config else text))
    elif args.write_config:
        where = f"rig at {emulator.folder}, " if emulator.rig is not None else \
            f"CAN drive {args.node_id} on udp_multicast {args.can_channel}:{args.can_port}, "
        print(f"gpcd emulate: {where}inclinometer on {emulator.pty.port}, "
              f"config in {args.write_config}")
    else:
        sys.stdout.write(text)
    sys.stdout.flush()
    end = None if args.duration is None else time.monotonic() + args.duration
    emulator.run(lambda: stopping or (end is not None and time.monotonic() >= end))


def _summary(args: argparse.Namespace, emulator: Emulator, text: str | None) -> dict[str, Any]:
    """What ``--json`` prints once the rig is up."""
    drive = emulator.can_drive
    return {"inclinometer_port": emulator.pty.port,
            "rig_dir": str(emulator.folder) if emulator.rig is not None else None,
            "can": None if drive is None else {**drive.bus_options, "node_id": drive.node_id,
                                               "tpdo": args.tpdo, "rpdo": args.rpdo},
            "config_path": args.write_config, "config": text}
