"""The ``gpcd`` command line: one module per command under :mod:`gpcd.commands`, loaded lazily.

Only the dispatched command's module is imported, so a control command (``status``, ``stop``,
``zero`` in systemd's ``ExecStopPost=``) does not pay for numpy and scipy; ``--help`` lists every
command from :data:`COMMANDS` without importing any of them.

Exit statuses (DESIGN.md): 0 success; 1 a runtime failure; 2 bad input, as one line naming the
file, the key and the reason; 3 the daemon ended after a safety fault. Every one-line error is
printed here, once, as ``gpcd COMMAND: error: MESSAGE``: any :class:`gpcd.errors.GpcdError`,
with the exit status it carries (:func:`main`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from gpcd.config import Config, load
from gpcd.configreader import ConfigError
from gpcd.errors import EXIT_FAILURE, GpcdError, RuntimeFailure, UsageError

COMMANDS: dict[str, tuple[str, str]] = {
    "gain": ("gain", "print the GPC gain K of eq (13)"),
    "simulate": ("simulate", "simulate the closed loop on the nonlinear plant"),
    "plot": ("plot", "plot telemetry CSVs as the paper's Fig. 7 / 8"),
    "start": ("start", "run the control daemon (foreground unless --detach)"),
    "status": ("control", "the daemon's state, timing and sensors"),
    "stop": ("control", "stop the daemon safely; returns once it has exited"),
    "arm": ("control", "disarmed -> idle: the controller engages near upright"),
    "reset": ("control", "clear a latched fault (the daemon returns to disarmed)"),
    "zero": ("zero", "write zero torque to the configured motor (no daemon)"),
    "bench": ("bench", "measure whether this computer holds the control rate"),
    "emulate": ("emulate", "emulate a rig (pty inclinometer, counter, IIO DAC or a CANopen "
                "drive) for the real drivers"),
    "calibrate": ("calibrate", "estimate the inclinometer bias from the wheel's drift"),
    "sweep": ("sweep", "robustness map over two parameters"),
    "identify": ("identify", "identify the plant (ml, I, i2) from runs' telemetry"),
    "probe": ("probe", "read the sensors live; the motor is not touched"),
    "jog": ("jog", "a small torque pulse, pendulum held, to check the encoder and motor signs"),
    "config": ("config", "list the packaged configs, print one (a start for your own)"),
    "monitor": ("monitor", "live view of the running daemon in a browser (read-only)"),
}
"""Command → (its module of :mod:`gpcd.commands`, whose ``register(subparsers)`` adds it with
its arguments; the one-line help ``gpcd --help`` shows)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


class _Version(argparse.Action):
    """``--version``: ``gpcd <version>`` from the installed distribution's metadata."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print gpcd's version and exit")

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> NoReturn:
        sys.stdout.write(f"gpcd {version()}\n")
        parser.exit()


def version() -> str:
    """The installed ``gpcd`` distribution's version (``gpcd.__version__`` when not installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("gpcd")
    except PackageNotFoundError:
        from gpcd import __version__

        return __version__


def add_common(parser: argparse.ArgumentParser, *, json_flag: bool = True) -> None:
    """``--config FILE`` (default: the packaged sim config) and, where it prints, ``--json``."""
    parser.add_argument("--config", metavar="FILE", help="YAML config (default: packaged sim)")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON")


def config_of(args: argparse.Namespace) -> Config:
    """The ``--config`` of ``args``, loaded and checked, its driver kinds against the registry's
    (:func:`driver_kinds`): a command that builds no driver (``gain``, ``status``) refuses a typo
    in a kind as well, before any other check of the drivers."""
    return load(args.config, driver_kinds)


def driver_kinds(role: str, kind: str) -> Sequence[str]:
    """The kinds to name for ``role``: the built-in ones when ``kind`` is one of them, else every
    kind the registry knows, plug-ins included. No driver module is imported."""
    from drivers.registry import BUILTIN, known_kinds

    # A built-in kind is taken without listing the installed plug-ins (an entry-point scan of
    # every distribution: tens of ms on each control command's start).
    return list(BUILTIN[role]) if kind in BUILTIN[role] else known_kinds(role)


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


def command_of(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names: its first word not an option, if it is one of
    :data:`COMMANDS` (``gpcd`` itself has only options without values)."""
    for word in argv:
        if word == "--":
            return None
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser, with ``command``'s module registered in full and every other command as a
    stub carrying only its help line (so ``--help`` lists all without importing them)."""
    parser = _Parser(prog="gpcd", description="GPC controller daemon for an inertia-wheel "
                     "inverted pendulum (Chemori & Touati 2013).")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    module = COMMANDS[command][0] if command is not None else None
    for name, (owner, help_text) in COMMANDS.items():
        if owner != module:
            sub.add_parser(name, help=help_text)
        elif name == command:
            importlib.import_module(f"gpcd.commands.{owner}").register(sub)
    return parser


def _message(exc: BaseException, prog: str) -> str:
    """The exception's text without a prefix of its own (``gpcd sweep: ``, ``gpcd: ``), as one
    line: the prefix is added once, by :func:`main`."""
    text = " ".join(str(exc).split("\n"))
    for prefix in (f"{prog}: ", "gpcd: ", f"{prog.removeprefix('gpcd ')}: ", "error: "):
        text = text.removeprefix(prefix)
    return text


_NUMERICS_KEYS = {"gpcd.estimator": "estimator", "gpcd.gpc": "controller", "gpcd.lqr": "controller",
                  "gpcd.gain": "controller", "gpcd.model": "plant", "sim": "sim"}
"""The module whose numerics failed → the config section whose values drove them."""


def _numerical_failure(exc: BaseException) -> str | None:
    """For an overflow, a singular matrix or an ill-conditioned problem in the numerics a config
    drives, the config section to name (``estimator`` for the Kalman design, …); else None.

    The values are each within their bounds (:mod:`gpcd.config`), but some combinations still
    defeat a solver; that is bad input (exit 2), not a traceback.
    """
    numpy = sys.modules.get("numpy")
    frames = []
    tb = exc.__traceback__
    while tb is not None:
        frames.append(tb.tb_frame.f_globals.get("__name__", ""))
        tb = tb.tb_next
    numeric = (isinstance(exc, (OverflowError, FloatingPointError))
               or (numpy is not None and isinstance(exc, numpy.linalg.LinAlgError))
               or (isinstance(exc, ValueError) and bool(frames)
                   and frames[-1].split(".")[0] in ("numpy", "scipy")))
    if not numeric:
        return None
    for name in reversed(frames):
        for module, key in _NUMERICS_KEYS.items():
            if name == module or name.startswith(module + "."):
                return key
    return None


def _user_error(exc: Exception, args: argparse.Namespace | None, prog: str) -> GpcdError | None:
    """``exc`` as an error a user can act on: a :class:`GpcdError` as it is; any other
    ``OSError`` (a state or runtime folder that cannot be written) as a :class:`RuntimeFailure`;
    a numerical failure as a :class:`ConfigError` naming the section that drove it; None for
    anything else (a bug: its traceback is for us)."""
    if isinstance(exc, GpcdError):
        return exc
    if isinstance(exc, OSError):
        return RuntimeFailure(f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
    key = _numerical_failure(exc)
    if key is None:
        return None
    source = getattr(args, "config", None) or "the packaged config"
    return ConfigError(str(source), key, "the numerics fail on these values "
                       f"({_message(exc, prog)[:120]}); bring them nearer a rig's")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``gpcd ARGV``; every error a user can act on is one line on stderr, and the exit
    status is its :attr:`GpcdError.exit_status`."""
    words = list(sys.argv[1:] if argv is None else argv)
    command = command_of(words)
    prog = "gpcd" if command is None else f"gpcd {command}"
    args = None
    try:
        args = build_parser(command).parse_args(words)
        status: int = args.func(args)
        return status
    except BrokenPipeError:
        # The reader went away (``gpcd probe | head -1``): not an error of ours; no message,
        # and stdout to /dev/null so the interpreter's last flush does not complain.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        error = _user_error(exc, args, prog)
        if error is None:
            raise
        print(f"{prog}: error: {_message(error, prog)}", file=sys.stderr)
        return error.exit_status


def run() -> NoReturn:
    sys.exit(main())
