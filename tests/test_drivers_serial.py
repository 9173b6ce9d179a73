"""``kind: serial`` inclinometer on a pty pair and on pyserial's ``loop://``."""

from __future__ import annotations

import math
import os
import threading
import time
import tty
from collections.abc import Iterator

import pytest
from drivertools import make

from drivers.base import DriverError
from drivers.frames import BinaryFormat, encode_ascii, encode_binary
from drivers.serial_inclinometer import BACKLOG_WARNING_NS, SerialInclinometer
from gpcd.configreader import ConfigError
from gpcd.runtime.clock import VirtualClock

BINARY = {"format": "binary", "header": "55 53", "frame_length": 8,
          "field": {"offset": 2, "type": "int16le", "scale": 0.01}, "checksum": "crc16-modbus"}
FMT = BinaryFormat(b"\x55\x53", 8, 2, "int16le", 0.01, "crc16-modbus")


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    """(master fd, slave path) of a raw pty; the slave end is kept open as a sensor's would be."""
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def settle() -> None:
    """Let the pty carry the bytes to the other end."""
    time.sleep(0.02)


def serial_on(port: str, clock: VirtualClock | None = None, **options: object
              ) -> SerialInclinometer:
    driver = make("inclinometer", "serial", {"port": port, **BINARY, **options}, clock=clock)
    assert isinstance(driver, SerialInclinometer)
    return driver


def test_streaming_frames_newest_wins_stamped_on_arrival(pty: tuple[int, str]) -> None:
    master, port = pty
    clock = VirtualClock(5_000)
    with serial_on(port, clock) as drv:
        assert drv.poll() is None  # a silent sensor is no sample, and no fault
        os.write(master, encode_binary(FMT, 1.0) + encode_binary(FMT, -2.5))
        settle()
        clock.advance(1000)
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(-2.5))
        assert s.stamp_ns == 6_000
        assert drv.poll() is None
        assert drv.fault_reason is None and drv.bad_bytes == 0
        assert drv.counters()["frames"] == 2 and drv.counters()["samples"] == 1


def test_garbage_truncation_and_bad_checksums_are_counted_and_skipped(
        pty: tuple[int, str]) -> None:
    master, port = pty
    with serial_on(port) as drv:
        bad = bytearray(encode_binary(FMT, 30.0))
        bad[-2] ^= 0x40
        noise = b"\x13\x55\x00" + encode_binary(FMT, 20.0)[:5] + bytes(bad)
        os.write(master, noise + encode_binary(FMT, 3.25))
        settle()
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(3.25))
        assert drv.bad_bytes == len(noise)
        # A frame split across two polls is assembled, not counted as bad.
        frame = encode_binary(FMT, -4.0)
        os.write(master, frame[:3])
        settle()
        assert drv.poll() is None
        os.write(master, frame[3:])
        settle()
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(-4.0))
        assert drv.bad_bytes == len(noise)


def test_a_backlog_is_dropped_but_for_its_newest_tail(pty: tuple[int, str]) -> None:
    master, port = pty
    clock = VirtualClock(1_000)
    with serial_on(port, clock) as drv:
        os.write(master, encode_binary(FMT, -1.0)[:5])
        settle()
        assert drv.poll() is None  # an unfinished frame held by the scanner
        # A stall: 1000 frames waiting, more than Linux shows at once (4095 bytes); each old
        # frame handed out would be stamped "now".
        stream = b"".join(encode_binary(FMT, i / 100) for i in range(1000))
        os.set_blocking(master, False)  # a pty that cannot take it all fails, not hangs
        assert os.write(master, stream) == len(stream)
        settle()
        for _ in range(3):  # the kernel moves the rest in behind the first 4095 bytes
            clock.advance(1_000)
            s = drv.poll()
            if s is not None:
                break
            settle()
        assert s is not None and s.value == pytest.approx(math.radians(9.99))
        assert drv.poll() is None
        counters = drv.counters()
        assert counters["bad_bytes"] == 0 and counters["samples"] == 1
        # Every byte is stale or in a decoded frame: none is counted bad.
        assert counters["stale_bytes"] + counters["frames"] * 8 == 5 + len(stream)
        assert counters["stale_bytes"] > len(stream) // 3
        os.write(master, encode_binary(FMT, 0.5))
        settle()
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(0.5))


def test_a_dropped_backlog_is_a_warning_for_a_second(pty: tuple[int, str]) -> None:
    """``warning`` (``gpcd status``, logged on change) names the drop while it is recent."""
    master, port = pty
    clock = VirtualClock(1_000)
    with serial_on(port, clock) as drv:
        os.write(master, encode_binary(FMT, 0.5))
        settle()
        assert drv.poll() is not None and drv.warning is None  # keeping up: no warning
        os.set_blocking(master, False)
        assert os.write(master, encode_binary(FMT, 1.0) * 1000) == 8000
        settle()
        drv.poll()
        assert drv.counters()["stale_bytes"] > 0
        assert drv.warning is not None and "backlog" in drv.warning and port in drv.warning
        clock.advance(BACKLOG_WARNING_NS - 1_000)
        assert drv.warning is not None
        clock.advance(1_000)
        assert drv.warning is None


def test_an_ascii_backlog_restarts_at_a_line(pty: tuple[int, str]) -> None:
    master, port = pty
    drv = make("inclinometer", "serial", {"port": port, "format": "ascii"})
    assert isinstance(drv, SerialInclinometer)
    with drv:
        stream = b"".join(encode_ascii(i / 1000) for i in range(500))  # 3500 bytes waiting
        os.write(master, b"\n" + stream)
        settle()
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(0.499))
        assert drv.poll() is None
        # The tail starts at a line: the cut costs stale bytes, never bad ones.
        assert drv.bad_bytes == 0
        assert drv.counters()["stale_bytes"] == 1 + len(stream) - 7 * drv.counters()["frames"]


def test_vanished_device_is_a_fault_not_an_exception(pty: tuple[int, str]) -> None:
    master, port = pty
    with serial_on(port) as drv:
        os.write(master, encode_binary(FMT, 1.0))
        settle()
        assert drv.poll() is not None
        os.close(master)  # the USB adapter is unplugged
        assert drv.poll() is None
        assert drv.fault_reason is not None and port in drv.fault_reason
        assert drv.poll() is None


def test_request_response_sensor_gets_its_poll_bytes(pty: tuple[int, str]) -> None:
    master, port = pty
    with serial_on(port, poll="A5 01") as drv:
        assert drv.poll() is None
        settle()
        assert os.read(master, 16) == b"\xa5\x01"
        os.write(master, encode_binary(FMT, 0.5))
        settle()
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(0.5))


def test_a_full_transmit_buffer_drops_requests_instead_of_hanging(pty: tuple[int, str]) -> None:
    master, port = pty
    drv = serial_on(port, poll=" ".join(["A5"] * 64))
    drv.open()
    polls = 0

    def run() -> None:
        nonlocal polls
        # The master is never read: the pty's buffer fills within a few hundred requests.
        for polls in range(1, 5001):  # noqa: B007 - read by the test after the thread ends
            drv.poll()

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(60.0)  # a hang detector, not a timing threshold: the polls take milliseconds
    hung = worker.is_alive()
    if hung:
        os.close(master)  # the stuck write fails with EIO and the thread ends
    worker.join(5.0)
    drv.close()
    assert not hung, f"poll() blocked on a full transmit buffer after {polls} polls"
    assert polls == 5000 and drv.fault_reason is None
    assert drv.counters()["write_timeouts"] > 4000


def test_mounting_offset_and_sign_on_loop_url() -> None:
    drv = make("inclinometer", "serial", {"port": "loop://", "format": "ascii",
                                          "offset_deg": 1.5, "sign": -1})
    assert isinstance(drv, SerialInclinometer)
    with drv:
        assert drv.serial is not None
        drv.serial.write_timeout = None  # the test's own writes into the loop may wait
        drv.serial.write(b"garbage\n" + encode_ascii(4.0))
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(-math.radians(4.0 - 1.5))
        assert drv.bad_bytes == len(b"garbage\n")


def test_ascii_pattern_picks_its_group() -> None:
    drv = make("inclinometer", "serial", {"port": "loop://", "format": "ascii",
                                          "pattern": r"P=([-\d.]+)"})
    assert isinstance(drv, SerialInclinometer)
    with drv:
        assert drv.serial is not None
        drv.serial.write_timeout = None  # the test's own writes into the loop may wait
        drv.serial.write(b"125\r\nT=25.0 P=-7.125\r\n")  # opened mid-line
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(math.radians(-7.125))


def test_open_failures_name_the_device(pty: tuple[int, str]) -> None:
    missing = make("inclinometer", "serial", {"port": "/dev/ttyNOPE9"})
    with pytest.raises(DriverError, match="/dev/ttyNOPE9"):
        missing.open()
    _, port = pty
    with serial_on(port):
        second = make("inclinometer", "serial", {"port": port, **BINARY})
        with pytest.raises(DriverError, match=port):
            second.open()  # exclusive: another process already has the port


@pytest.mark.parametrize("options,key", [
    ({"bogus": 1}, "drivers.inclinometer.bogus"),
    ({"header": "zz"}, "drivers.inclinometer.header"),
    ({"field": {"offset": 6}}, "drivers.inclinometer.field.offset"),
    ({"header": ""}, "drivers.inclinometer.header"),
    ({"frame_length": 4}, "drivers.inclinometer.frame_length"),  # 2 + 2 + a 2-byte CRC
    ({"frame_length": 5, "checksum": "sum8", "field": {"type": "int32le"}},
     "drivers.inclinometer.frame_length"),
    ({"field": {"type": "int64le"}}, "drivers.inclinometer.field.type"),
    ({"checksum": "md5"}, "drivers.inclinometer.checksum"),
    ({"format": "ascii", "pattern": "(("}, "drivers.inclinometer.pattern"),
    ({"sign": 2}, "drivers.inclinometer.sign"),
    ({"baudrate": 0}, "drivers.inclinometer.baudrate"),
])
def test_bad_options_are_refused_by_dotted_key(options: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as info:
        make("inclinometer", "serial", {**BINARY, **options})
    assert info.value.key == key
