"""gpcd.runtime.sdnotify against a fake NOTIFY_SOCKET: a datagram socket bound in a temporary
folder, or under an abstract name, standing in for systemd."""

from __future__ import annotations

import os
import signal
import socket
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType

import pytest

from gpcd.runtime.sdnotify import Notifier, parse_address, ping_interval_ns


class Receiver:
    """systemd's end: a bound AF_UNIX datagram socket."""

    def __init__(self, address: str | bytes) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.setblocking(False)

    def messages(self) -> list[bytes]:
        got = []
        while True:
            try:
                got.append(self.sock.recv(4096))
            except BlockingIOError:
                return got


@pytest.fixture
def path_receiver(tmp_path: Path) -> Iterator[tuple[Receiver, dict[str, str]]]:
    path = tmp_path / "notify"
    receiver = Receiver(str(path))
    yield receiver, {"NOTIFY_SOCKET": str(path)}
    receiver.sock.close()


@pytest.fixture
def abstract_receiver() -> Iterator[tuple[Receiver, dict[str, str]]]:
    name = f"gpcd-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    receiver = Receiver(b"\0" + name.encode())
    yield receiver, {"NOTIFY_SOCKET": "@" + name}
    receiver.sock.close()


@pytest.fixture
def no_hang() -> Iterator[None]:
    """Fail, rather than hang, if a send blocks."""
    def expire(signum: int, frame: FrameType | None) -> None:
        raise TimeoutError("a notification blocked")
    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(10)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("fixture", ["path_receiver", "abstract_receiver"])
def test_ready_status_stopping_reach_the_socket(fixture: str,
                                                request: pytest.FixtureRequest) -> None:
    receiver, environ = request.getfixturevalue(fixture)
    notifier = Notifier.from_environ(environ)
    assert notifier.enabled and notifier.problem is None
    assert notifier.watchdog_interval_ns is None
    assert notifier.ready()
    assert notifier.status("running\nat 100 Hz")
    assert notifier.stopping()
    assert receiver.messages() == [b"READY=1", b"STATUS=running at 100 Hz", b"STOPPING=1"]
    assert (notifier.sent, notifier.failures) == (3, 0)
    notifier.close()
    notifier.close()
    assert not notifier.ready() and receiver.messages() == []


def test_watchdog_pings_every_half_of_watchdog_usec(
        path_receiver: tuple[Receiver, dict[str, str]]) -> None:
    receiver, environ = path_receiver
    notifier = Notifier.from_environ({**environ, "WATCHDOG_USEC": "2000000",
                                      "WATCHDOG_PID": str(os.getpid())})
    assert notifier.watchdog_interval_ns == 1_000_000_000
    t0 = 5_000_000_000
    pinged = []
    for ms in range(0, 3500, 10):  # a 100 Hz loop's completed cycles over 3.5 s
        notifier.tick(t0 + ms * 1_000_000)
        if receiver.messages() == [b"WATCHDOG=1"]:
            pinged.append(ms)
    assert pinged == [0, 1000, 2000, 3000]


def test_after_a_stall_one_ping_not_a_burst(
        path_receiver: tuple[Receiver, dict[str, str]]) -> None:
    receiver, environ = path_receiver
    notifier = Notifier.from_environ({**environ, "WATCHDOG_USEC": "100000"})
    notifier.tick(0)
    notifier.tick(1_000_000_000)  # the loop was stuck for 20 intervals
    notifier.tick(1_010_000_000)
    notifier.tick(1_050_000_000)
    assert receiver.messages() == [b"WATCHDOG=1"] * 3


def test_watchdog_of_another_process_is_not_pinged(
        path_receiver: tuple[Receiver, dict[str, str]]) -> None:
    receiver, environ = path_receiver
    notifier = Notifier.from_environ({**environ, "WATCHDOG_USEC": "2000000",
                                      "WATCHDOG_PID": str(os.getpid() + 1)})
    assert notifier.enabled and notifier.watchdog_interval_ns is None
    for t in range(0, 10_000_000_000, 100_000_000):
        notifier.tick(t)
    assert receiver.messages() == []


@pytest.mark.parametrize("environ, interval", [
    ({"WATCHDOG_USEC": "500000"}, 250_000_000),
    ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}, None),
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "soon"}, None),
    ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "me"}, None),
    ({}, None),
])
def test_ping_interval(environ: dict[str, str], interval: int | None) -> None:
    assert ping_interval_ns(environ, pid=4242) == interval


def test_no_notify_socket_is_a_no_op() -> None:
    notifier = Notifier.from_environ({"WATCHDOG_USEC": "2000000"})
    assert not notifier.enabled and notifier.problem is None
    assert notifier.watchdog_interval_ns is None
    assert not notifier.ready() and not notifier.status("x") and not notifier.stopping()
    notifier.tick(10**18)
    assert (notifier.sent, notifier.failures) == (0, 0)
    notifier.close()


@pytest.mark.parametrize("value", ["relative/notify", "@", "vsock:2:1234"])
def test_an_unusable_address_is_a_no_op_that_says_why(value: str) -> None:
    notifier = Notifier.from_environ({"NOTIFY_SOCKET": value})
    assert not notifier.enabled
    assert notifier.problem == f"unsupported NOTIFY_SOCKET address {value!r}"
    with pytest.raises(ValueError):
        parse_address(value)


def test_addresses() -> None:
    assert parse_address("/run/systemd/notify") == b"/run/systemd/notify"
    assert parse_address("@sd-notify") == b"\0sd-notify"


def test_a_vanished_receiver_is_counted_not_raised(
        tmp_path: Path, no_hang: None) -> None:
    path = tmp_path / "notify"
    receiver = Receiver(str(path))
    notifier = Notifier.from_environ({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000"})
    assert notifier.ready()
    receiver.sock.close()  # the path remains: ECONNREFUSED
    assert not notifier.status("still here")
    path.unlink()  # now ENOENT
    notifier.tick(10**9)
    assert not notifier.stopping()
    assert (notifier.sent, notifier.failures) == (1, 3)
    again = Receiver(str(path))  # a receiver at the same path again: sends resume
    assert notifier.ready()
    assert again.messages() == [b"READY=1"]


def test_a_full_receiver_never_blocks(path_receiver: tuple[Receiver, dict[str, str]],
                                      no_hang: None) -> None:
    receiver, environ = path_receiver
    notifier = Notifier.from_environ(environ)
    attempts = 5000  # far beyond net.unix.max_dgram_qlen and any socket buffer; never read
    for _ in range(attempts):
        notifier.status("x" * 200)
    assert notifier.sent > 0 and notifier.failures > 0
    assert notifier.sent + notifier.failures == attempts
    assert len(receiver.messages()) == notifier.sent


def test_tick_when_not_due_allocates_nothing(
        path_receiver: tuple[Receiver, dict[str, str]]) -> None:
    _receiver, environ = path_receiver
    notifier = Notifier.from_environ({**environ, "WATCHDOG_USEC": "2000000"})
    now = 7_000_000_000
    notifier.tick(now)  # pings; the next one is due a second later

    def blocks_over(call: Callable[[int], None]) -> int:
        for _ in range(1000):
            call(now)
        before = sys.getallocatedblocks()
        for _ in range(100_000):
            call(now)
        return sys.getallocatedblocks() - before

    # The same loop around a call that does nothing: what the measurement itself leaves.
    assert blocks_over(notifier.tick) <= blocks_over(lambda now_ns: None)
    assert notifier.sent == 1
