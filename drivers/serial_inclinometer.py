"""``kind: serial`` inclinometer: a sensor on a serial line (pyserial: a path or any pyserial URL).

The framing is configuration (:mod:`drivers.frames`): ``format: binary`` frames with a header,
an angle field and a checksum, or ``format: ascii`` lines. A poll writes the ``poll`` request (for
request/response sensors), reads whatever has arrived without waiting, and keeps the newest valid
reading, stamped on arrival with the loop's clock. The mounting: θ1 = sign × (reading − offset_deg).
"""

from __future__ import annotations

import math
import os
import struct
from typing import Any

import serial

from drivers.base import NOTHING, Clock, DriverContext, DriverError, Inclinometer, Sample
from drivers.frames import (
    CHECKSUM_LENGTHS,
    FIELD_TYPES,
    BinaryFormat,
    BinaryScanner,
    LineScanner,
    compile_pattern,
    parse_hex,
)
from gpcd.configreader import Section

MAX_READ = 2048
"""Bytes parsed per poll at most (two of the longest frames). More waiting is a backlog, a stall
or a burst: parsed over several cycles, each old frame would be stamped "now" and corrupt the
velocity estimate, so the older part is dropped (``stale_bytes``) and the newest tail parsed.
The cap stays below :data:`TTY_VISIBLE` for a backlog to show."""

TTY_VISIBLE = 4095
"""Bytes of a tty's input Linux shows as waiting at most (n_tty's buffer; pyserial's loop:// holds
4096): a read that large may have more of a backlog behind it, moved in asynchronously."""

MAX_DRAIN_READS = 32
"""Reads per poll at most while dropping a backlog, so a flooding line cannot hold the loop."""

BACKLOG_WARNING_NS = 1_000_000_000
"""[ns] How long the warning of a dropped backlog lasts after the last drop."""


def binary_format(options: Section) -> BinaryFormat:
    """The ``format: binary`` keys of a serial section (header, frame_length, field, checksum)."""
    header = hex_bytes(options, "header", "55 53")
    if not header:
        raise options.error("header", "must be at least one byte, such as \"55 53\"")
    field = options.section("field")
    fmt_args: dict[str, Any] = {
        "header": header,
        "frame_length": options.integer("frame_length", 8, minval=len(header) + 1, maxval=1024),
        "offset": field.integer("offset", len(header), minval=0, maxval=1023),
        "type": field.choice("type", "int16le", tuple(FIELD_TYPES)),
        "scale": field.number("scale", 0.01),
        "checksum": options.choice("checksum", "none", tuple(CHECKSUM_LENGTHS)),
    }
    field.finish()
    if fmt_args["scale"] == 0.0:
        raise field.error("scale", "must not be 0")
    shortest = (len(header) + struct.calcsize(FIELD_TYPES[fmt_args["type"]])
                + CHECKSUM_LENGTHS[fmt_args["checksum"]])
    if fmt_args["frame_length"] < shortest:
        raise options.error("frame_length", f"must be at least {shortest} (the header, a "
                            f"{fmt_args['type']} field and the {fmt_args['checksum']} checksum), "
                            f"not {fmt_args['frame_length']}")
    try:
        return BinaryFormat(**fmt_args)
    except ValueError as exc:
        raise field.error("offset", str(exc)) from None


def hex_bytes(options: Section, name: str, default: str) -> bytes:
    text = options.string(name, default)
    try:
        return parse_hex(text)
    except ValueError:
        raise options.error(name, f"must be hex bytes such as \"55 53\", not {text!r}") from None


class SerialInclinometer(Inclinometer):
    """θ1 from a serial inclinometer; ``scanner`` is a :class:`BinaryScanner` or
    :class:`LineScanner`."""

    def __init__(self, port: str, baudrate: int, scanner: BinaryScanner | LineScanner,
                 clock: Clock, *, request: bytes = b"", offset_deg: float = 0.0, sign: int = 1,
                 exclusive: bool = True, low_latency: bool = True) -> None:
        super().__init__()
        self.port = port
        self.baudrate = baudrate
        self.scanner = scanner
        self.clock = clock
        self.request = request
        self.offset_deg = offset_deg
        self.rad_per_deg = sign * math.pi / 180.0
        self.exclusive = exclusive
        self.low_latency = low_latency
        self.low_latency_active = False
        self.write_timeouts = 0
        self.short_writes = 0
        self.stale_bytes = 0
        self.dropped_ns: int | None = None
        """When a backlog was last dropped [ns, on the loop's clock]."""
        self.backlog_warning = (f"inclinometer {port} is behind: a backlog of old frames was "
                                "dropped (a stalled loop, a burst, or a baud rate too slow for "
                                "the sensor's output rate)")
        self.serial: serial.SerialBase | None = None
        self.fd = -1
        """The descriptor of a posix port, written directly: pyserial 3.5's posix ``write``
        retries EAGAIN forever when ``write_timeout`` is 0, so a full transmit buffer would hang
        the loop."""

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> SerialInclinometer:
        port = options.string("port", "/dev/ttyUSB0")
        baudrate = options.integer("baudrate", 115200, minval=50, maxval=12_000_000)
        fmt = options.choice("format", "binary", ("binary", "ascii"))
        scanner: BinaryScanner | LineScanner
        if fmt == "binary":
            scanner = BinaryScanner(binary_format(options))
        else:
            try:
                scanner = LineScanner(compile_pattern(options.optional_string("pattern")))
            except ValueError as exc:
                raise options.error("pattern", str(exc)) from None
        return cls(port, baudrate, scanner, ctx.clock,
                   request=hex_bytes(options, "poll", ""),
                   offset_deg=options.number("offset_deg", 0.0, minval=-180.0, maxval=180.0),
                   sign=options.sign("sign"),
                   exclusive=options.boolean("exclusive", True),
                   low_latency=options.boolean("low_latency", True))

    def open(self) -> None:
        try:
            ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0,
                                        write_timeout=0, exclusive=self.exclusive)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverError(f"inclinometer: cannot open {self.port}: {exc}") from None
        if self.low_latency and hasattr(ser, "set_low_latency_mode"):
            try:
                ser.set_low_latency_mode(True)
                self.low_latency_active = True
            except (ValueError, OSError, NotImplementedError):
                # ptys and some USB adapters have no ASYNC_LOW_LATENCY: optional by design.
                self.low_latency_active = False
        ser.reset_input_buffer()
        self.scanner.reset()
        fd = getattr(ser, "fd", None)
        if isinstance(fd, int) and fd >= 0:
            os.set_blocking(fd, False)
            self.fd = fd
        self.serial = ser

    def close(self) -> None:
        if self.serial is not None:
            self.serial.close()
            self.serial = None
            self.fd = -1

    def _read(self, sample: Sample) -> int:
        ser = self.serial
        if ser is None:
            return NOTHING
        try:
            request = self.request
            if request:
                # A full transmit buffer (a stopped reader, XOFF, a slow baud) is back-pressure,
                # not a lost device: the request is dropped and the sensor timeout decides if
                # the answers stop.
                if self.fd >= 0:
                    try:
                        if os.write(self.fd, request) < len(request):
                            self.short_writes += 1
                    except BlockingIOError:
                        self.write_timeouts += 1
                else:
                    try:
                        ser.write(request)
                    except serial.SerialTimeoutException:
                        self.write_timeouts += 1
            waiting = ser.in_waiting
            if not waiting:
                return NOTHING
            data = ser.read(waiting)
            behind = False
            if waiting > MAX_READ:
                data, behind = self._newest_tail(ser, data, waiting)
        except (serial.SerialException, OSError) as exc:
            self.fault_reason = f"inclinometer {self.port} lost: {exc}"
            return NOTHING
        now = self.clock()
        scanner = self.scanner
        degrees = scanner.feed(data)
        self.bad_bytes = scanner.bad_bytes
        if degrees is None or behind:
            # With more of the backlog still behind, even its newest frame is old.
            return NOTHING
        sample.value = (degrees - self.offset_deg) * self.rad_per_deg
        return now

    def _newest_tail(self, ser: serial.SerialBase, data: bytes, waiting: int
                     ) -> tuple[bytes, bool]:
        """Drain the rest of a backlog begun by ``data`` (``waiting`` bytes long): the newest
        bytes from the first frame or line start in the last :data:`MAX_READ`, the rest counted
        as stale, and whether the last read filled the kernel's buffer (more may be behind)."""
        total = len(data)
        for _ in range(MAX_DRAIN_READS):
            more_waiting = ser.in_waiting
            if not more_waiting:
                break
            waiting = more_waiting
            more = ser.read(waiting)
            total += len(more)
            data = data[-MAX_READ:] + more
        scanner = self.scanner
        held = len(scanner.buffer)
        begin = scanner.restart(data, max(0, len(data) - MAX_READ))
        self.stale_bytes += held + total - (len(data) - begin)
        self.dropped_ns = self.clock()
        return data[begin:], waiting >= TTY_VISIBLE

    @property
    def warning(self) -> str | None:
        """A backlog was dropped within the last :data:`BACKLOG_WARNING_NS`."""
        dropped = self.dropped_ns
        if dropped is not None and self.clock() - dropped < BACKLOG_WARNING_NS:
            return self.backlog_warning
        return None

    def counters(self) -> dict[str, int]:
        return {"samples": self.samples, "frames": self.scanner.frames,
                "bad_bytes": self.bad_bytes, "write_timeouts": self.write_timeouts,
                "short_writes": self.short_writes, "stale_bytes": self.stale_bytes,
                "low_latency": int(self.low_latency_active)}
