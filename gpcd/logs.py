"""Event logging through structlog: JSON lines for journald when stdout is not a TTY, readable
console lines otherwise. Never called from the control cycle itself, only around it and in its
slack."""

from __future__ import annotations

import logging
import sys
from typing import TextIO

import structlog


def configure(stream: TextIO | None = None, *, json_lines: bool | None = None) -> None:
    """Route structlog events to ``stream`` (default stdout) in the format its reader expects."""
    out = stream if stream is not None else sys.stdout
    if json_lines is None:
        json_lines = not out.isatty()
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if json_lines
        else structlog.dev.ConsoleRenderer(colors=False))
    structlog.configure(
        processors=[structlog.processors.add_log_level,
                    structlog.processors.TimeStamper(fmt="iso", utc=True),
                    renderer],
        wrapper_class=structlog.make_filtering_bound_logger(logging.INFO),
        logger_factory=structlog.PrintLoggerFactory(out),
        cache_logger_on_first_use=False,
    )


def get() -> structlog.typing.FilteringBoundLogger:
    return structlog.get_logger("gpcd")  # type: ignore[no-any-return]


def silent() -> structlog.typing.FilteringBoundLogger:
    """A logger that prints nothing: for the daemon's service inside ``gpcd bench``."""
    return structlog.wrap_logger(  # type: ignore[no-any-return]
        structlog.ReturnLogger(), processors=[],
        wrapper_class=structlog.make_filtering_bound_logger(logging.CRITICAL))
