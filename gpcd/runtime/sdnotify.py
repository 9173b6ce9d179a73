"""systemd's service notification protocol (sd_notify(3)), spoken without a dependency.

A notification is one datagram of newline-separated ``KEY=VALUE`` assignments sent to the
AF_UNIX socket that ``$NOTIFY_SOCKET`` names: a file-system path (``/run/systemd/notify``) or an
abstract name written ``@name``. The daemon sends ``READY=1`` once its loop runs, ``WATCHDOG=1``
from the loop every half of ``$WATCHDOG_USEC`` while cycles complete, and ``STOPPING=1``.

Every send is non-blocking (``MSG_DONTWAIT``): a receiver that is gone, refuses or has a full
queue costs one failed system call, counted in :attr:`Notifier.failures`; nothing blocks or
raises into the control loop. Without ``$NOTIFY_SOCKET`` (not started by systemd) the notifier
does nothing.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping

_NEVER_NS = 1 << 63
"""A deadline later than any ``time.monotonic_ns()`` reading: the watchdog is never due."""


def parse_address(value: str) -> bytes:
    """The socket address of a ``$NOTIFY_SOCKET`` value, as bytes for ``sendto``.

    ``/path`` → the path; ``@name`` → the abstract name (a leading NUL byte). Raises
    :class:`ValueError` for anything else (a relative path, systemd ≥ 254's ``vsock:``).
    """
    if value.startswith("/"):
        return os.fsencode(value)
    if value.startswith("@") and len(value) > 1:
        return b"\0" + os.fsencode(value[1:])
    raise ValueError(f"unsupported NOTIFY_SOCKET address {value!r}")


def ping_interval_ns(environ: Mapping[str, str], pid: int) -> int | None:
    """Half of ``$WATCHDOG_USEC`` in nanoseconds, or None when the watchdog is not ours.

    systemd sets ``$WATCHDOG_PID`` to the process it expects pings from; when it is set and is
    not ``pid``, pings from here would be ignored (and a forked child would inherit the duty).
    """
    usec_text = environ.get("WATCHDOG_USEC")
    if not usec_text:
        return None
    pid_text = environ.get("WATCHDOG_PID")
    try:
        usec = int(usec_text)
        if pid_text and int(pid_text) != pid:
            return None
    except ValueError:
        return None
    if usec <= 0:
        return None
    return usec * 500  # half the timeout, in ns: usec * 1000 / 2


class Notifier:
    """Sends notifications to systemd; a no-op when not started under a notify socket.

    Parameters
    ----------
    address
        The socket address (see :func:`parse_address`); None for a no-op notifier.
    watchdog_interval_ns
        Ping interval [ns], half of systemd's watchdog timeout; None when no watchdog is set.
    problem
        Why a notify socket that the environment names is not used; None otherwise.
    """

    __slots__ = ("_sock", "_address", "watchdog_interval_ns", "_interval_ns", "_next_ping_ns",
                 "sent", "failures", "problem")

    def __init__(self, address: bytes | None, watchdog_interval_ns: int | None = None,
                 problem: str | None = None) -> None:
        self._address = address or b""
        self._sock: socket.socket | None = None
        self.problem = problem
        if address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)
            except OSError as exc:
                self.problem = f"cannot open a notify socket: {exc.strerror}"
        self.watchdog_interval_ns = watchdog_interval_ns if self._sock is not None else None
        self._interval_ns = self.watchdog_interval_ns or 0
        self._next_ping_ns = 0 if self.watchdog_interval_ns is not None else _NEVER_NS
        self.sent = 0
        """Notifications delivered to the socket."""
        self.failures = 0
        """Notifications dropped: receiver gone, refusing, or its queue full."""

    @classmethod
    def from_environ(cls, environ: Mapping[str, str] = os.environ) -> Notifier:
        """The notifier systemd's environment asks for: ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC``,
        ``$WATCHDOG_PID``. Never raises; an unusable address gives a no-op notifier whose
        :attr:`problem` says why."""
        value = environ.get("NOTIFY_SOCKET")
        if not value:
            return cls(None)
        try:
            address = parse_address(value)
        except ValueError as exc:
            return cls(None, problem=str(exc))
        return cls(address, ping_interval_ns(environ, os.getpid()))

    @property
    def enabled(self) -> bool:
        """True when notifications go to a socket."""
        return self._sock is not None

    def send(self, message: bytes) -> bool:
        """Send one datagram of ``KEY=VALUE`` lines; True if the socket took it."""
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.sendto(message, socket.MSG_DONTWAIT, self._address)
        except OSError:
            self.failures += 1
            return False
        self.sent += 1
        return True

    def ready(self) -> bool:
        """``READY=1``: start-up is complete (Type=notify units leave "activating")."""
        return self.send(b"READY=1")

    def stopping(self) -> bool:
        """``STOPPING=1``: the daemon has begun its stop."""
        return self.send(b"STOPPING=1")

    def status(self, text: str) -> bool:
        """``STATUS=text``: one line shown by ``systemctl status``."""
        return self.send(b"STATUS=" + text.replace("\n", " ").encode("utf-8", "replace"))

    def tick(self, now_ns: int) -> None:
        """Send ``WATCHDOG=1`` if an interval has passed since the last ping, at ``now_ns``
        (monotonic, ns). Called after every completed cycle; when not due it only compares two
        integers and allocates nothing. The first call pings at once."""
        if now_ns < self._next_ping_ns:
            return
        # From now, not from the missed deadline: after a stall, one ping, not a burst.
        self._next_ping_ns = now_ns + self._interval_ns
        self.send(b"WATCHDOG=1")

    def close(self) -> None:
        """Close the socket; later calls do nothing. Safe to call twice."""
        sock, self._sock = self._sock, None
        self._next_ping_ns = _NEVER_NS
        if sock is not None:
            sock.close()
