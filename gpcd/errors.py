"""gpcd's exception tree: every error a user can act on is a :class:`GpcdError` carrying the exit
status the command line ends with (DESIGN.md: 1 a runtime failure, 2 bad input).

In the manner of python-can's ``CanError``: one root, a few classes beside the code that raises
them (``ConfigError`` in :mod:`gpcd.configreader`, ``DriverError`` in ``drivers/base.py``,
``AlreadyRunning`` in ``gpcd/runtime/pidfile.py``, ``ControlError`` and its kinds in
``gpcd/runtime/control_socket.py``, ``UnstableGainError`` in ``gpcd/gpc.py``), built-in bases
kept where a caller may expect them (``ConfigError`` is a ``ValueError``, ``NoAnswer`` a
``TimeoutError``). :func:`gpcd.cli.main` prints any of them as one line and exits with its
:attr:`GpcdError.exit_status`. A leaf module: it imports nothing, so ``drivers`` and the numerics
may use it without depending on the rest of ``gpcd``.
"""

from __future__ import annotations

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_FAULT = 0, 1, 2, 3
"""The command line's exit statuses (DESIGN.md): success; a runtime failure; bad input; the
daemon ended after a safety fault."""


class GpcdError(Exception):
    """The root: an error a user can act on, printed as one line; :attr:`exit_status` is the
    command's exit status."""

    exit_status: int = 1
    """1: a runtime failure (a port that will not open, another daemon, no daemon to talk to);
    2: bad input (a config value, an argument), as the ``EXIT_*`` table above says."""


class UsageError(GpcdError):
    """Bad arguments: exit status 2."""

    exit_status = 2


class RuntimeFailure(GpcdError):
    """A runtime failure a user can act on (no daemon, a port that will not open): exit 1."""
