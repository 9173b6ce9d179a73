"""``gpcd zero [--force] [--json]``: write zero torque to the configured motor without a daemon.

systemd's ExecStopPost= runs it after every stop, covering the exits where the daemon could
not zero the motor itself (SIGKILL, a crash of the interpreter). While a daemon runs it would
write the motor again in its next cycle, so ``zero`` refuses then (exit 1) unless ``--force``.
"A daemon runs" means a live process holds the pid file's lock: a pid file or running marker
left by a killed daemon never stops the zero.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import cast

from gpcd.cli import add_common, config_of, print_json
from gpcd.errors import EXIT_OK, RuntimeFailure
from gpcd.runtime import paths
from gpcd.runtime.pidfile import holder


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("zero", help="write zero torque to the configured motor (no daemon)")
    add_common(p)
    p.add_argument("--force", action="store_true",
                   help="write zero even while a daemon runs (it drives the motor again "
                        "in its next cycle)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    runtime = paths.control_dir(config.runtime)
    running = None if args.force else _daemon_pid(runtime)
    if running is not None:
        pid = f"pid {running}" if running > 0 else "pid unknown"
        raise RuntimeFailure(f"gpcd ({pid}) is running on {runtime} and drives the motor: "
                             "run gpcd stop first, or gpcd zero --force")
    # the drivers (and python-can, for a CAN motor) only once the zero is going to be written
    from drivers.base import DriverContext, MotorOutput
    from drivers.registry import build, opened

    motor = cast(MotorOutput, build(config.drivers.motor, "motor",
                                    DriverContext.from_config(config, time.monotonic_ns)))
    with opened(motor=motor):
        pass  # opened() writes the zero on the way in and again on the way out
    # drivers never raise from write(): a zero that did not go out is the driver's zero_failed
    if motor.zero_failed:
        raise RuntimeFailure(f"motor not zeroed: {motor.fault_reason or 'the write failed'}")
    kind = config.drivers.motor.kind
    if args.json:
        print_json({"motor": kind, "zeroed": True, "forced": bool(args.force)})
    else:
        print(f"motor ({kind}) at zero")
    return EXIT_OK


def _daemon_pid(runtime: Path) -> int | None:
    """The pid holding ``runtime``'s pid file lock (-1 if unreadable), None if nobody does."""
    try:
        return holder(runtime / paths.PID_FILE)
    except PermissionError:
        raise RuntimeFailure(f"cannot tell whether gpcd runs on {runtime} (permission "
                             "denied): use sudo, or gpcd zero --force") from None
