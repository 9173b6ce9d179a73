"""Event logging through structlog: JSON lines for journald when stdout is not a TTY, readable
console lines otherwise. Never called from the control cycle itself, only around it and in its
slack.

A sink that fails (a closed pipe, a full disk) never raises into the daemon: the line goes to
stderr instead, or is dropped, and :func:`dropped` counts it. When stdout or stderr is the
journal (``$JOURNAL_STREAM`` names its device and inode), every line written to it carries its
syslog priority prefix (``<3>`` error … ``<7>`` debug, sd-daemon(3)), so ``journalctl -p err``
finds the faults.
"""

from __future__ import annotations

import io
import logging
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

import structlog

from gpcd.runtime import safefile

PRIORITIES: Mapping[str, int] = {
    "critical": 2, "fatal": 2, "exception": 3, "error": 3, "err": 3, "warning": 4, "warn": 4,
    "msg": 6, "info": 6, "debug": 7}
"""syslog priority of each structlog method (sd-daemon's SD_CRIT … SD_DEBUG)."""
STDERR_PRIORITY = 3
"""What a library writes to stderr (warnings, tracebacks) is filed as an error."""
STDOUT_PRIORITY = 6
DETACHED_LOG_MAX_BYTES = 1 << 20
"""The detached daemon's log rotates to ``gpcd.log.1`` past this size [bytes]."""


class _Counter:
    dropped = 0


def dropped() -> int:
    """Event lines the configured sink could not take since start (sent to stderr or lost)."""
    return _Counter.dropped


def on_journal(fd: int, environ: Mapping[str, str] = os.environ) -> bool:
    """Whether ``fd`` is the journal stream systemd connected (``JOURNAL_STREAM=dev:inode``)."""
    expected = environ.get("JOURNAL_STREAM", "")
    try:
        st = os.fstat(fd)
    except OSError:
        return False
    return bool(expected) and expected == f"{st.st_dev}:{st.st_ino}"


def _prefixed(text: str, priority: int) -> str:
    """``text``'s lines, each with ``<priority>`` unless it already carries one."""
    return "".join(line if line[:1] == "<" and line[2:3] == ">" and line[1:2].isdigit()
                   else f"<{priority}>{line}" for line in text.splitlines(keepends=True))


class PrefixedStream(io.TextIOBase):
    """A text stream giving every complete line a syslog priority prefix, for what libraries
    print to ``sys.stdout`` / ``sys.stderr`` under journald. Never raises: a line the stream
    underneath refuses is counted and dropped."""

    def __init__(self, inner: TextIO, priority: int) -> None:
        self.inner = inner
        self.priority = priority
        self._partial = ""
        self._midline = False
        """A flush sent the start of the current line, prefix included: its rest gets none."""

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self.inner.fileno()

    def isatty(self) -> bool:
        return False

    def write(self, s: str) -> int:
        text = self._partial + s
        cut = text.rfind("\n") + 1
        self._partial = text[cut:]
        if cut:
            head, rest = text[:cut], ""
            if self._midline:
                end = head.index("\n") + 1
                head, rest = head[:end], head[end:]
                _deliver(self.inner, head)
                head, self._midline = rest, False
            if head:
                _deliver(self.inner, _prefixed(head, self.priority))
        return len(s)

    def flush(self) -> None:
        """Send what is buffered, a line's start included (journald joins it with its rest)."""
        if self._partial:
            text, self._partial = self._partial, ""
            _deliver(self.inner, text if self._midline else _prefixed(text, self.priority))
            self._midline = True
            return
        try:
            self.inner.flush()
        except (OSError, ValueError):
            _Counter.dropped += 1


def _deliver(stream: TextIO, text: str) -> bool:
    """Write and flush ``text``; False (counted) when the stream refused it."""
    try:
        stream.write(text)
        stream.flush()
        return True
    except (OSError, ValueError):  # a closed pipe, a full disk, a closed file
        _Counter.dropped += 1
        try:
            if stream.fileno() == 1:
                _silence(1)
        except (OSError, ValueError):
            pass
        return False


def _silence(fd: int) -> None:
    """Point ``fd`` at /dev/null, so the interpreter's own flush at exit finds no broken pipe
    (which would turn a clean exit into status 120)."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
    except OSError:
        pass


def journal_streams(environ: Mapping[str, str] = os.environ) -> None:
    """Under journald, wrap ``sys.stdout`` / ``sys.stderr`` in :class:`PrefixedStream` (each that
    is the journal stream), so a library's print also carries a priority."""
    if on_journal(1, environ) and not isinstance(sys.stdout, PrefixedStream):
        sys.stdout = PrefixedStream(sys.stdout, STDOUT_PRIORITY)
    if on_journal(2, environ) and not isinstance(sys.stderr, PrefixedStream):
        sys.stderr = PrefixedStream(sys.stderr, STDERR_PRIORITY)


class Sink:
    """structlog's logger: one method per level, each writing the rendered line to ``stream``.

    With ``prefix`` every line carries its syslog priority. With ``rotate`` (the detached log,
    open on fds 1 and 2) the file moves to ``rotate.1`` past ``max_bytes`` and a new one takes
    fds 1 and 2. A failing write goes to stderr, else is dropped; either way it is counted.
    """

    def __init__(self, stream: TextIO, *, prefix: bool = False, rotate: Path | None = None,
                 max_bytes: int = DETACHED_LOG_MAX_BYTES) -> None:
        self.stream = stream
        self.prefix = prefix
        self.rotate = rotate
        self.max_bytes = max_bytes
        self.size = 0
        self.broken = False
        """Set at the first refused write: later lines go straight to the fallback."""
        if rotate is not None:
            try:
                self.size = os.fstat(stream.fileno()).st_size
            except (OSError, ValueError):
                self.size = 0

    def _emit(self, priority: int, message: str) -> None:
        line = message + "\n"
        if self.prefix:
            line = _prefixed(line, priority)
        if not self.broken:
            if _deliver(self.stream, line):
                self.size += len(line)
                if self.rotate is not None and self.size > self.max_bytes:
                    self._rotate()
                return
            self.broken = True
        else:
            _Counter.dropped += 1
        if self.stream is not sys.stderr and self.rotate is None:
            fallback = sys.stderr
            try:
                fallback.write(_prefixed(line, priority)
                               if isinstance(fallback, PrefixedStream) else line)
                fallback.flush()
            except (OSError, ValueError):
                pass

    def _rotate(self) -> None:
        assert self.rotate is not None
        self.size = 0
        try:
            self.stream.flush()
            os.replace(self.rotate, self.rotate.with_name(self.rotate.name + ".1"))
            fd = safefile.create(self.rotate, 0o640)
        except OSError:
            _Counter.dropped += 1
            return
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)

    def msg(self, message: str) -> None:
        self._emit(6, message)

    def debug(self, message: str) -> None:
        self._emit(7, message)

    def info(self, message: str) -> None:
        self._emit(6, message)

    def warning(self, message: str) -> None:
        self._emit(4, message)

    def error(self, message: str) -> None:
        self._emit(3, message)

    def critical(self, message: str) -> None:
        self._emit(2, message)

    log = msg
    warn = warning
    err = exception = error
    fatal = critical


def configure(stream: TextIO | None = None, *, json_lines: bool | None = None,
              rotate: Path | None = None, max_bytes: int = DETACHED_LOG_MAX_BYTES) -> None:
    """Route structlog events to ``stream`` (default stdout) in the format its reader expects:
    prefixed for journald when it is the journal stream, rotated when ``rotate`` names the
    file behind fds 1 and 2 (the detached daemon's log)."""
    out = stream if stream is not None else sys.stdout
    if json_lines is None:
        json_lines = not out.isatty()
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if json_lines
        else structlog.dev.ConsoleRenderer(colors=False))
    try:
        journal = on_journal(out.fileno())
    except (OSError, ValueError):
        journal = False
    inner = out.inner if isinstance(out, PrefixedStream) else out
    sink = Sink(inner, prefix=journal, rotate=rotate, max_bytes=max_bytes)

    def factory(*args: Any) -> Sink:
        return sink

    structlog.configure(
        processors=[structlog.processors.add_log_level,
                    structlog.processors.TimeStamper(fmt="iso", utc=True),
                    renderer],
        wrapper_class=structlog.make_filtering_bound_logger(logging.INFO),
        logger_factory=factory,
        cache_logger_on_first_use=False,
    )


def get() -> structlog.typing.FilteringBoundLogger:
    return structlog.get_logger("gpcd")  # type: ignore[no-any-return]


def silent() -> structlog.typing.FilteringBoundLogger:
    """A logger that prints nothing: for the daemon's service inside ``gpcd bench``."""
    return structlog.wrap_logger(  # type: ignore[no-any-return]
        structlog.ReturnLogger(), processors=[],
        wrapper_class=structlog.make_filtering_bound_logger(logging.CRITICAL))
