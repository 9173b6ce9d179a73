"""Inclinometer wire formats: binary frames and ASCII lines, as pure codecs and scanners.

The FAS-G's protocol is not public, so the framing is configuration (issue 4): a binary frame is
``header`` + payload + checksum, ``frame_length`` bytes in all, one angle field at ``offset``
(degrees = raw × scale); an ASCII sensor sends one reading per line. :func:`encode_binary` and
:func:`decode_binary` are pure and byte-exact; the scanners hold the bytes of an unfinished frame
between polls, resynchronise on the header after garbage, truncated frames and bad checksums, and
count every byte they reject. The serial driver and the rig emulator share these codecs.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass

FIELD_TYPES: dict[str, str] = {
    "int16le": "<h", "int16be": ">h", "uint16le": "<H", "uint16be": ">H",
    "int32le": "<i", "int32be": ">i", "float32le": "<f", "float32be": ">f",
}
"""Field type name → struct format."""

CHECKSUM_LENGTHS: dict[str, int] = {"none": 0, "sum8": 1, "xor8": 1, "crc16-modbus": 2}
"""Checksum name → its length in bytes, at the end of the frame."""


def sum8(data: bytes | bytearray | memoryview) -> int:
    """The low byte of the sum of ``data``."""
    return sum(data) & 0xFF


def xor8(data: bytes | bytearray | memoryview) -> int:
    """The exclusive-or of the bytes of ``data``."""
    x = 0
    for b in data:
        x ^= b
    return x


def _crc16_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC16_TABLE = _crc16_table()


def crc16_modbus(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/MODBUS (poly 0x8005 reflected, init 0xFFFF); sent low byte first."""
    crc = 0xFFFF
    table = _CRC16_TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def checksum_bytes(kind: str, data: bytes | bytearray | memoryview) -> bytes:
    """The checksum ``kind`` of ``data`` as it is sent (CRC-16/MODBUS little-endian)."""
    if kind == "none":
        return b""
    if kind == "sum8":
        return bytes((sum8(data),))
    if kind == "xor8":
        return bytes((xor8(data),))
    if kind == "crc16-modbus":
        return crc16_modbus(data).to_bytes(2, "little")
    raise ValueError(f"unknown checksum {kind!r}")


@dataclass(frozen=True)
class BinaryFormat:
    """A fixed-length frame: ``header`` at 0, the angle field at ``offset``, checksum at the end.

    ``scale`` is degrees per raw unit. Raises ValueError when the parts do not fit.
    """

    header: bytes
    frame_length: int
    offset: int
    type: str = "int16le"
    scale: float = 1.0
    checksum: str = "none"

    def __post_init__(self) -> None:
        if not self.header:
            raise ValueError("header must have at least one byte")
        if self.type not in FIELD_TYPES:
            raise ValueError(f"type must be one of {', '.join(FIELD_TYPES)}")
        if self.checksum not in CHECKSUM_LENGTHS:
            raise ValueError(f"checksum must be one of {', '.join(CHECKSUM_LENGTHS)}")
        end = self.frame_length - CHECKSUM_LENGTHS[self.checksum]
        if self.offset < len(self.header) or self.offset + self.field_size > end:
            raise ValueError(f"field at offset {self.offset} ({self.field_size} bytes) must lie "
                             f"between the {len(self.header)}-byte header and the checksum of a "
                             f"{self.frame_length}-byte frame")

    @property
    def field_size(self) -> int:
        return struct.calcsize(FIELD_TYPES[self.type])

    @property
    def body_length(self) -> int:
        """Bytes covered by the checksum: everything before it."""
        return self.frame_length - CHECKSUM_LENGTHS[self.checksum]


def parse_hex(text: str) -> bytes:
    """``"55 53"`` or ``"5553"`` → ``b"\\x55\\x53"``; raises ValueError."""
    return bytes.fromhex(text.replace("0x", "").replace(",", " "))


def encode_binary(fmt: BinaryFormat, degrees: float, filler: bytes = b"") -> bytes:
    """One frame carrying ``degrees`` (rounded to the field's resolution for integer types).

    Bytes not owned by the header, field or checksum are ``filler`` (zero-padded).
    Raises ValueError when the value does not fit the field.
    """
    code = FIELD_TYPES[fmt.type]
    raw: float | int = degrees / fmt.scale
    if code[-1] != "f":
        raw = round(raw)
    frame = bytearray(fmt.frame_length)
    frame[:len(fmt.header)] = fmt.header
    spare = fmt.body_length - len(fmt.header)
    frame[len(fmt.header):len(fmt.header) + min(spare, len(filler))] = filler[:spare]
    try:
        struct.pack_into(code, frame, fmt.offset, raw)
    except struct.error as exc:
        raise ValueError(f"{degrees} deg does not fit a {fmt.type} field: {exc}") from None
    frame[fmt.body_length:] = checksum_bytes(fmt.checksum, memoryview(frame)[:fmt.body_length])
    return bytes(frame)


def decode_binary(fmt: BinaryFormat, frame: bytes | bytearray | memoryview,
                  start: int = 0) -> float | None:
    """Degrees from the frame at ``frame[start:]``, or None if its header, length, checksum or
    value (non-finite) is wrong."""
    end = start + fmt.frame_length
    if len(frame) < end or frame[start:start + len(fmt.header)] != fmt.header:
        return None
    body_end = start + fmt.body_length
    kind = fmt.checksum
    if kind != "none":
        body = memoryview(frame)[start:body_end]
        if kind == "crc16-modbus":
            ok = crc16_modbus(body) == frame[body_end] | (frame[body_end + 1] << 8)
        elif kind == "sum8":
            ok = sum8(body) == frame[body_end]
        else:
            ok = xor8(body) == frame[body_end]
        if not ok:
            return None
    (raw,) = struct.unpack_from(FIELD_TYPES[fmt.type], frame, start + fmt.offset)
    degrees = raw * fmt.scale
    return degrees if math.isfinite(degrees) else None


class BinaryScanner:
    """Finds valid frames in a byte stream fed piecewise; keeps the newest angle.

    :meth:`feed` returns the degrees of the newest valid frame completed by the new bytes, or
    None. ``bad_bytes`` counts every byte skipped: garbage before a header, and the first byte of
    any frame that failed its checksum (the scan resumes at the next header, so a truncated
    frame followed by a whole one costs only the truncated part). Without a checksum a frame
    counts only when a header or the end of the bytes follows it.
    """

    __slots__ = ("fmt", "buffer", "bad_bytes", "frames")

    def __init__(self, fmt: BinaryFormat) -> None:
        self.fmt = fmt
        self.buffer = bytearray()
        self.bad_bytes = 0
        self.frames = 0

    def reset(self) -> None:
        """Forget the unfinished frame (the port was reopened)."""
        self.buffer.clear()

    def restart(self, data: bytes | bytearray, start: int) -> int:
        """Forget the unfinished frame before a gap in the stream; the offset in ``data`` of the
        first header at or after ``start`` (``start`` when there is none) to feed from."""
        self.buffer.clear()
        j = data.find(self.fmt.header, start)
        return start if j < 0 else j

    def feed(self, data: bytes) -> float | None:
        fmt = self.fmt
        buf = self.buffer
        buf += data
        header = fmt.header
        hlen = len(header)
        length = fmt.frame_length
        unchecked = fmt.checksum == "none"
        n = len(buf)
        newest = None
        i = 0
        while True:
            j = buf.find(header, i)
            if j < 0:
                # A header split across two reads: keep its possible beginning.
                keep = max(i, n - len(header) + 1)
                self.bad_bytes += keep - i
                i = keep
                break
            self.bad_bytes += j - i
            i = j
            if n - i < length:
                break
            value = decode_binary(fmt, buf, i)
            if value is not None and unchecked:
                # Without a checksum, a truncated frame followed by a whole one decodes as a
                # frame: trust one only when a header, or the end of the bytes, follows it.
                after = i + length
                rest = n - after
                if rest >= hlen:
                    if not buf.startswith(header, after):
                        value = None
                elif rest and buf[after:] != header[:rest]:
                    value = None
                elif rest:
                    break  # the start of a header, or not: the next bytes tell
            if value is None:
                self.bad_bytes += 1
                i += 1
            else:
                newest = value
                self.frames += 1
                i += length
        del buf[:i]
        return newest


DEFAULT_PATTERN = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
"""The first number on a line."""

MAX_LINE = 256
"""Bytes in a line at most (without its newline): a longer one is garbage, a wrong baudrate or
binary data, never a reading."""

_NOT_TEXT = re.compile(rb"[^\t\r\x20-\x7e]")
"""A byte no ASCII sensor sends: a line holding one is noise or a wrong baudrate."""


def decode_ascii(pattern: re.Pattern[bytes], line: bytes | bytearray) -> float | None:
    """Degrees from one line (without its newline): the pattern's first group, or its whole
    match when it has no group; None if it does not match or is not a finite number."""
    match = pattern.search(line)
    if match is None:
        return None
    try:
        degrees = float(match.group(1) if pattern.groups else match.group(0))
    except (TypeError, ValueError):
        return None
    return degrees if math.isfinite(degrees) else None


def encode_ascii(degrees: float, decimals: int = 3) -> bytes:
    """A reading as an ASCII line, ``b"-1.234\\r\\n"``."""
    return b"%.*f\r\n" % (decimals, degrees)


def compile_pattern(text: str | None) -> re.Pattern[bytes]:
    """The line pattern (default: the first number); raises ValueError for a bad regex."""
    try:
        return re.compile((text or DEFAULT_PATTERN).encode())
    except re.error as exc:
        raise ValueError(f"not a regular expression: {exc}") from None


class LineScanner:
    """Readings per line in a byte stream fed piecewise; keeps the newest, counts bad bytes.

    A line is trusted only from its beginning: after :meth:`reset` (the port's opening, which
    usually lands mid-line) and after an overlong line the scanner is out of sync and discards
    everything through the next newline. A line that does not parse, is longer than
    :data:`MAX_LINE` or holds bytes outside printable ASCII (plus tab and CR) costs its length
    and newline.
    """

    __slots__ = ("pattern", "buffer", "bad_bytes", "frames", "in_sync")

    def __init__(self, pattern: re.Pattern[bytes]) -> None:
        self.pattern = pattern
        self.buffer = bytearray()
        self.bad_bytes = 0
        self.frames = 0
        self.in_sync = False

    def reset(self) -> None:
        """Forget the unfinished line; the next bytes may start anywhere in a line."""
        self.buffer.clear()
        self.in_sync = False

    def restart(self, data: bytes | bytearray, start: int) -> int:
        """Forget the unfinished line before a gap in the stream; the offset in ``data`` of the
        first line start at or after ``start`` to feed from (``start``, out of sync, when no
        newline follows it)."""
        self.buffer.clear()
        j = data.find(b"\n", start - 1 if start else 0)  # data[start] may begin a line
        self.in_sync = j >= 0
        return start if j < 0 else j + 1

    def feed(self, data: bytes) -> float | None:
        buf = self.buffer
        buf += data
        newest = None
        i = 0
        while True:
            j = buf.find(b"\n", i)
            if j < 0:
                break
            if not self.in_sync:
                self.bad_bytes += j + 1 - i
                self.in_sync = True
            elif j - i > MAX_LINE or _NOT_TEXT.search(buf, i, j) is not None:
                self.bad_bytes += j + 1 - i
            else:
                line = buf[i:j].rstrip(b"\r")
                if line:
                    value = decode_ascii(self.pattern, line)
                    if value is None:
                        self.bad_bytes += j + 1 - i
                    else:
                        newest = value
                        self.frames += 1
            i = j + 1
        del buf[:i]
        if len(buf) > MAX_LINE:
            # The rest of this line, when its newline comes, is no reading either.
            self.bad_bytes += len(buf)
            buf.clear()
            self.in_sync = False
        return newest
