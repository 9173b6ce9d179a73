"""``gpcd calibrate [RUN.csv] [--settle S] [--json]``: the inclinometer's mounting bias from the
wheel's steady drift in a run (:mod:`gpcd.tools.calibrate`), and the ``offset_deg`` that cancels it.

Without RUN.csv the config is simulated (``--duration``), which is how it is tested: a sim with a
known ``sim.sensor_model.inclinometer.bias_deg`` must give it back.
"""

from __future__ import annotations

import argparse

import numpy as np

from gpcd.cli import add_common, config_of, positive_float, print_json
from gpcd.configreader import ConfigError
from gpcd.errors import EXIT_OK, UsageError
from gpcd.tools.calibrate import CalibrationError, calibrate

MAX_DURATION_S = 3600.0
"""The longest simulated calibration run [s]: its rows are kept, about 40 MB an hour at 100 Hz."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("calibrate", help="estimate the inclinometer bias from the wheel's drift")
    add_common(p)
    p.add_argument("run", nargs="?", metavar="RUN.csv",
                   help="telemetry of a run at rest (default: simulate the config)")
    p.add_argument("--settle", type=float, default=5.0, metavar="S",
                   help="seconds after engaging to ignore (default 5)")
    p.add_argument("--duration", type=positive_float, default=20.0, metavar="S",
                   help="simulated seconds when no RUN.csv is given (default 20, at most "
                   f"{MAX_DURATION_S:g}: the run is kept whole)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    if args.settle < 0:
        raise UsageError("gpcd calibrate: --settle must be >= 0")
    if args.duration > MAX_DURATION_S:
        raise UsageError(f"gpcd calibrate: --duration is at most {MAX_DURATION_S:g} s")
    try:
        cal = calibrate(config, args.run, args.settle, args.duration)
    except CalibrationError as exc:
        raise UsageError(f"gpcd calibrate: {exc}") from None
    except ConfigError:
        raise  # names its file and key already
    except ValueError as exc:  # the numerics refused the simulated config
        raise UsageError(f"{config.source}: {exc}") from None
    if args.json:
        print_json(cal.to_json())
        return EXIT_OK
    lo, hi = cal.window_s
    print(f"wheel drift      {cal.wheel_speed_rad_s:+.2f} rad/s over {lo:.2f}-{hi:.2f} s "
          f"({cal.rows} rows), mean torque {cal.mean_torque_nm:+.4f} N m")
    source = "the simulated loop" if config.estimator.kind == "kalman" else "the gain's -K0/K2"
    print(f"drift per degree {cal.drift_rad_s_per_deg:+.2f} rad/s per degree of bias ({source})")
    print(f"bias             {cal.bias_deg:+.4f} deg")
    print(f"proposed         drivers.inclinometer.offset_deg: {cal.offset_deg:.4f}")
    if not np.isfinite(cal.bias_deg):
        raise UsageError("gpcd calibrate: no finite estimate")
    return EXIT_OK
