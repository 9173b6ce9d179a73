"""gpcd.errors: one exception tree whose classes carry their exit status, mapped by
:func:`gpcd.cli.main` in one place (issue 9 item 6)."""

from __future__ import annotations

import argparse
import ast
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from drivers.base import DriverError
from gpcd import errors
from gpcd.configreader import ConfigError
from gpcd.errors import GpcdError, RuntimeFailure, UsageError
from gpcd.gain import GainRefused
from gpcd.gpc import UnstableGainError
from gpcd.runtime.control_socket import ControlError, NoAnswer, NoDaemon, PermissionDenied
from gpcd.runtime.pidfile import AlreadyRunning
from gpcd.tools.calibrate import CalibrationError
from gpcd.tools.sweep import SweepError

Cli = Callable[[list[Any]], Any]

TREE = [
    # (the class, its exit status, the built-in base it keeps)
    (UsageError, errors.EXIT_USAGE, None),
    (ConfigError, errors.EXIT_USAGE, ValueError),
    (GainRefused, errors.EXIT_USAGE, ValueError),
    (UnstableGainError, errors.EXIT_USAGE, ValueError),
    (SweepError, errors.EXIT_USAGE, ValueError),
    (CalibrationError, errors.EXIT_USAGE, ValueError),
    (RuntimeFailure, errors.EXIT_FAILURE, None),
    (DriverError, errors.EXIT_FAILURE, None),
    (AlreadyRunning, errors.EXIT_FAILURE, None),
    (ControlError, errors.EXIT_FAILURE, None),
    (NoDaemon, errors.EXIT_FAILURE, None),
    (PermissionDenied, errors.EXIT_FAILURE, None),
    (NoAnswer, errors.EXIT_FAILURE, TimeoutError),
]


def _make(cls: type[GpcdError]) -> tuple[GpcdError, str]:
    """An instance of ``cls`` and the line ``gpcd gain`` prints for it (a message's own
    ``gpcd gain: `` prefix is not repeated)."""
    if issubclass(cls, ConfigError):
        return cls("cfg.yaml", "controller.horizon", "bad"), "cfg.yaml: controller.horizon: bad"
    return cls("gpcd gain: it went wrong"), "it went wrong"


@pytest.mark.parametrize(("cls", "status", "builtin"), TREE, ids=[c.__name__ for c, _, _ in TREE])
def test_every_error_is_a_gpcd_error_with_its_status(cls: type[GpcdError], status: int,
                                                     builtin: type[Exception] | None) -> None:
    assert issubclass(cls, GpcdError) and cls.exit_status == status
    if builtin is not None:
        assert issubclass(cls, builtin)


@pytest.mark.parametrize(("cls", "status", "builtin"), TREE, ids=[c.__name__ for c, _, _ in TREE])
def test_main_ends_with_the_errors_status(cls: type[GpcdError], status: int, builtin: Any,
                                          cli: Cli, monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever a command raises of the tree is one line, prefixed once, with its status."""
    from gpcd.commands import gain

    error, line = _make(cls)

    def fail(args: argparse.Namespace) -> int:
        raise error

    monkeypatch.setattr(gain, "main", fail)
    r = cli(["gain"])
    assert (r.status, r.out, r.err) == (status, "", f"gpcd gain: error: {line}\n")


def test_a_new_error_brings_its_own_status(cli: Cli, monkeypatch: pytest.MonkeyPatch) -> None:
    """No table to extend in cli: the class says how the command ends."""
    from gpcd.commands import gain

    class Odd(GpcdError):
        exit_status = 7

    def fail(args: argparse.Namespace) -> int:
        raise Odd("an odd one")

    monkeypatch.setattr(gain, "main", fail)
    r = cli(["gain"])
    assert (r.status, r.err) == (7, "gpcd gain: error: an odd one\n")


def test_a_bug_is_still_a_traceback(cli: Cli, monkeypatch: pytest.MonkeyPatch) -> None:
    from gpcd.commands import gain

    def fail(args: argparse.Namespace) -> int:
        raise RuntimeError("a bug")

    monkeypatch.setattr(gain, "main", fail)
    with pytest.raises(RuntimeError, match="a bug"):
        cli(["gain"])


def test_errors_is_a_leaf() -> None:
    """drivers and the numerics import it: it must import nothing (no cycle can pass by it)."""
    import gpcd.errors

    tree = ast.parse(Path(gpcd.errors.__file__).read_text("utf-8"))
    imports = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert [getattr(n, "module", None) for n in imports] == ["__future__"]
