"""The ``gpcd`` command line: one module per command under :mod:`gpcd.commands`.

Exit statuses (DESIGN.md): 0 success; 1 a runtime failure; 2 bad input, as one line naming the
file, the key and the reason; 3 the daemon ended after a safety fault.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from drivers.base import DriverError
from gpcd.config import Config, load
from gpcd.configreader import ConfigError
from gpcd.gpc import UnstableGainError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_FAULT = 0, 1, 2, 3

COMMANDS = ("gain", "simulate", "plot", "start", "control", "zero", "bench", "emulate",
            "calibrate", "sweep", "probe", "jog")
"""Modules of :mod:`gpcd.commands`, each with ``register(subparsers)``."""


class UsageError(Exception):
    """Bad arguments: one line, exit status 2."""


class RuntimeFailure(Exception):
    """A runtime failure a user can act on (no daemon, a port that will not open): exit 1."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


def add_common(parser: argparse.ArgumentParser, *, json_flag: bool = True) -> None:
    """``--config FILE`` (default: the packaged sim config) and, where it prints, ``--json``."""
    parser.add_argument("--config", metavar="FILE", help="YAML config (default: packaged sim)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON")


def config_of(args: argparse.Namespace) -> Config:
    return load(args.config)


def print_json(value: Any) -> None:
    json.dump(value, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gpcd", description="GPC controller daemon for an inertia-wheel "
                     "inverted pendulum (Chemori & Touati 2013).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"gpcd.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        status: int = args.func(args)
        return status
    except (UsageError, ConfigError, UnstableGainError) as exc:
        print(f"gpcd: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (RuntimeFailure, DriverError) as exc:
        print(f"gpcd: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as exc:  # a state or runtime folder that cannot be written, say
        print(f"gpcd: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (``gpcd status | head``): not an error of ours.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILURE


def run() -> NoReturn:
    sys.exit(main())
