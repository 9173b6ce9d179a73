"""``gpcd zero``: write zero torque to the configured motor without a daemon.

systemd's ExecStopPost= runs it after every stop, covering the exits where the daemon could
not zero the motor itself (SIGKILL, a crash of the interpreter).
"""

from __future__ import annotations

import argparse
import time
from typing import cast

from drivers.base import DriverContext, MotorOutput
from drivers.registry import build
from gpcd.cli import EXIT_OK, RuntimeFailure, add_common, config_of


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("zero", help="write zero torque to the configured motor (no daemon)")
    add_common(p, json_flag=False)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    motor = cast(MotorOutput, build(config.drivers.motor, "motor",
                                    DriverContext(config, time.monotonic_ns)))
    with motor:
        motor.zero()
        # drivers never raise from write(): a failed write shows as the driver's fault
        if motor.fault_reason is not None:
            raise RuntimeFailure(f"motor not zeroed: {motor.fault_reason}")
    print(f"motor ({config.drivers.motor.kind}) at zero")
    return EXIT_OK
