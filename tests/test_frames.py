"""drivers.frames, byte-exact: inclinometer binary frames (checksums against published values,
every field type), ASCII lines, and the scanners that resynchronise on both."""

from __future__ import annotations

import random
import struct

import pytest

from drivers.frames import (
    BinaryFormat,
    BinaryScanner,
    LineScanner,
    checksum_bytes,
    compile_pattern,
    crc16_modbus,
    decode_ascii,
    decode_binary,
    encode_ascii,
    encode_binary,
    parse_hex,
    sum8,
    xor8,
)


def crc16_bitwise(data: bytes) -> int:
    """CRC-16/MODBUS bit by bit, independent of the table-driven one."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


FMT = BinaryFormat(header=b"\x55\x53", frame_length=8, offset=2, type="int16le", scale=0.01,
                   checksum="crc16-modbus")


def test_checksums_against_published_values() -> None:
    assert crc16_modbus(b"123456789") == 0x4B37  # the CRC catalogue's check value
    # A Modbus RTU request from the specification's examples: 01 03 00 00 00 0A C5 CD.
    assert checksum_bytes("crc16-modbus", bytes.fromhex("01030000000A")) == b"\xc5\xcd"
    assert sum8(b"\xff\x02\x10") == 0x11
    assert xor8(b"\x0f\xf0\x55") == 0xAA
    data = bytes(random.Random(1).randrange(256) for _ in range(300))
    assert crc16_modbus(data) == crc16_bitwise(data)


def test_encode_binary_byte_exact() -> None:
    frame = encode_binary(FMT, 12.34)
    body = b"\x55\x53\xd2\x04\x00\x00"  # 1234 = 0x04d2, little-endian
    assert frame == body + crc16_bitwise(body).to_bytes(2, "little")
    be = BinaryFormat(b"\xaa", 7, 1, "float32be", 1.0, "sum8")
    f = encode_binary(be, -1.5)
    assert f == b"\xaa" + struct.pack(">f", -1.5) + b"\x00" + bytes((sum8(f[:6]),))
    x = BinaryFormat(b"\x68", 6, 1, "int32be", 0.001, "xor8")
    f = encode_binary(x, -0.002)
    assert f[:5] == b"\x68\xff\xff\xff\xfe" and f[5] == 0x68 ^ 0xFF ^ 0xFF ^ 0xFF ^ 0xFE


@pytest.mark.parametrize("type_", ["int16le", "int16be", "uint16le", "uint16be", "int32le",
                                   "int32be", "float32le", "float32be"])
@pytest.mark.parametrize("checksum", ["none", "sum8", "xor8", "crc16-modbus"])
def test_binary_round_trip_every_type_and_checksum(type_: str, checksum: str) -> None:
    fmt = BinaryFormat(b"\x55\x53", 10, 3, type_, 0.01, checksum)
    degrees = 12.25
    frame = encode_binary(fmt, degrees, filler=b"\x07")
    assert frame[2] == 7
    assert decode_binary(fmt, frame) == pytest.approx(degrees, abs=1e-6)


def test_decode_binary_rejects_bad_frames() -> None:
    frame = encode_binary(FMT, -3.0)
    assert decode_binary(FMT, frame) == pytest.approx(-3.0)
    for i in range(len(frame)):
        corrupted = bytearray(frame)
        corrupted[i] ^= 0x01
        assert decode_binary(FMT, corrupted) is None, i
    assert decode_binary(FMT, frame[:-1]) is None
    nan = BinaryFormat(b"\x55", 5, 1, "float32le", 1.0, "none")
    assert decode_binary(nan, b"\x55" + struct.pack("<f", float("nan"))) is None


def test_format_refuses_a_field_over_the_checksum() -> None:
    with pytest.raises(ValueError, match="offset"):
        BinaryFormat(b"\x55\x53", 6, 3, "int16le", 1.0, "crc16-modbus")
    with pytest.raises(ValueError, match="offset"):
        BinaryFormat(b"\x55\x53", 8, 1, "int16le", 1.0, "none")
    assert parse_hex("55 53") == parse_hex("0x55,0x53") == b"\x55\x53"


def test_scanner_resynchronises_after_garbage_truncation_and_bad_checksums() -> None:
    good = [encode_binary(FMT, d) for d in (1.0, 2.0, 3.0, 4.0)]
    bad_crc = bytearray(encode_binary(FMT, 99.0))
    bad_crc[-1] ^= 0xFF
    garbage = b"\x00\x55\x12\x53\xff"  # a lone header byte, not a header
    stream = (garbage + good[0] + good[1][:5] + good[2] + bytes(bad_crc) + b"\x55\x53"
              + good[3])
    scanner = BinaryScanner(FMT)
    assert scanner.feed(stream) == pytest.approx(4.0)
    assert scanner.frames == 3
    # garbage + the truncated frame + the bad frame + the stray header: everything but 3 frames.
    assert scanner.bad_bytes == len(stream) - 3 * FMT.frame_length
    assert scanner.feed(b"") is None


def test_scanner_without_checksum_needs_a_header_after_a_frame() -> None:
    fmt = BinaryFormat(b"\x55\x53", 8, 2, "int16le", 0.01, "none")
    a, b, c = (encode_binary(fmt, d) for d in (1.0, 2.0, 3.0))
    scanner = BinaryScanner(fmt)
    # A truncated frame then a whole one: the first 8 bytes decode, but no header follows.
    assert scanner.feed(a[:5] + b) == 2.0
    assert scanner.frames == 1 and scanner.bad_bytes == 5
    # A frame followed by half a header waits for the next bytes instead of guessing.
    assert scanner.feed(c + b"\x55") is None and len(scanner.buffer) == 9
    assert scanner.feed(b"\x53" + a[2:]) == 1.0
    assert scanner.frames == 3 and scanner.bad_bytes == 5
    # Followed by a byte that cannot begin a header: not a frame.
    assert scanner.feed(b + b"\x00") is None
    assert scanner.bad_bytes == 5 + 8 and len(scanner.buffer) == 1  # kept: a header's start?


def test_scanner_byte_by_byte_keeps_split_headers() -> None:
    stream = b"\x55" + b"".join(encode_binary(FMT, d) for d in (0.5, -0.5, 7.25))
    scanner = BinaryScanner(FMT)
    values = [v for b in stream if (v := scanner.feed(bytes((b,)))) is not None]
    assert values == pytest.approx([0.5, -0.5, 7.25])
    assert scanner.bad_bytes == 1
    assert len(scanner.buffer) == 0


def test_scanner_keeps_the_newest_and_the_unfinished_frame() -> None:
    scanner = BinaryScanner(FMT)
    frames = b"".join(encode_binary(FMT, d) for d in (1.0, 2.0)) + encode_binary(FMT, 3.0)[:4]
    assert scanner.feed(frames) == pytest.approx(2.0)
    assert len(scanner.buffer) == 4
    assert scanner.feed(encode_binary(FMT, 3.0)[4:]) == pytest.approx(3.0)
    assert scanner.bad_bytes == 0


def test_ascii_lines() -> None:
    default = compile_pattern(None)
    assert decode_ascii(default, b"X=-12.5 deg") == -12.5
    assert decode_ascii(default, b"no number") is None
    custom = compile_pattern(r"Y:\s*([-+]?\d+\.\d+)")
    assert decode_ascii(custom, b"X: 1.00 Y: -2.50") == -2.5
    assert encode_ascii(-1.5) == b"-1.500\r\n"
    assert encode_ascii(2.25, decimals=1) == b"2.2\r\n"  # round half to even, as printf
    scanner = LineScanner(default)
    assert scanner.feed(b"\r\n1.5\r\njunk\r\n2.") == 1.5
    assert scanner.feed(b"5\r\n") == 2.5
    assert scanner.frames == 2
    assert scanner.bad_bytes == len(b"\r\njunk\r\n")
    assert scanner.feed(b"x" * 300) is None
    assert scanner.bad_bytes == len(b"\r\njunk\r\n") + 300 and not scanner.buffer


def synced(scanner: LineScanner) -> LineScanner:
    """``scanner`` past the partial line it starts in, its bad bytes counted from here."""
    assert scanner.feed(b"\n") is None
    assert scanner.in_sync and scanner.bad_bytes == 1
    scanner.bad_bytes = 0
    return scanner


def test_ascii_first_line_after_open_is_discarded() -> None:
    # The port opens in the middle of "-12.345\r\n": its tail would read as 2.345.
    scanner = LineScanner(compile_pattern(None))
    assert scanner.feed(b"2.345\r\n") is None
    assert scanner.bad_bytes == len(b"2.345\r\n")
    assert scanner.feed(b"-12.345\r\n") == -12.345
    scanner.reset()  # the port reopened
    assert scanner.feed(b"45\r\n-1.0\r\n") == -1.0
    assert scanner.bad_bytes == len(b"2.345\r\n45\r\n") and scanner.frames == 2


def test_ascii_rest_of_an_overlong_line_is_discarded() -> None:
    scanner = synced(LineScanner(compile_pattern(None)))
    assert scanner.feed(b"x" * 300) is None
    assert not scanner.buffer
    assert scanner.feed(b"x 7\n") is None  # the end of the dropped line, not a reading
    assert scanner.bad_bytes == 300 + len(b"x 7\n")
    assert scanner.feed(b"8.5\n") == 8.5


def test_ascii_terminated_overlong_line_is_rejected() -> None:
    scanner = synced(LineScanner(compile_pattern(None)))
    line = b"a" * 997 + b" 7\n"
    assert scanner.feed(line + b"1.25\n") == 1.25
    assert scanner.bad_bytes == len(line) and scanner.frames == 1
    scanner = synced(LineScanner(compile_pattern(None)))
    assert scanner.feed(b"a" * 250 + b" 7\n") == 7.0  # MAX_LINE bytes: still a line


def test_ascii_lines_with_binary_bytes_are_rejected() -> None:
    scanner = synced(LineScanner(compile_pattern(None)))
    assert scanner.feed(b"\x81\x027.5\r\n\t-3.0\r\n") == -3.0
    assert scanner.bad_bytes == len(b"\x81\x027.5\r\n") and scanner.frames == 1


def test_ascii_random_bytes_give_no_readings() -> None:
    # A wrong baudrate: bytes with newlines among them, but no sensor's lines.
    rng = random.Random(7)
    scanner = LineScanner(compile_pattern(None))
    readings = 0
    for _ in range(200):
        if scanner.feed(bytes(rng.randrange(256) for _ in range(64))) is not None:
            readings += 1
    assert readings == 0 and scanner.frames == 0
    assert scanner.bad_bytes + len(scanner.buffer) == 200 * 64


def test_scanners_restart_at_the_first_frame_or_line_after_a_gap() -> None:
    frames = b"".join(encode_binary(FMT, d) for d in (1.0, 2.0, 3.0))
    binary = BinaryScanner(FMT)
    assert binary.feed(frames[:5]) is None and binary.buffer
    begin = binary.restart(frames, 3)  # from mid-frame: the next header
    assert begin == 8 and not binary.buffer
    assert binary.feed(frames[begin:]) == 3.0 and binary.frames == 2 and binary.bad_bytes == 0
    assert BinaryScanner(FMT).restart(b"\x00" * 20, 4) == 4  # no header: the scan counts it
    lines = b"1.0\n22.0\n3.0\n"
    text = synced(LineScanner(compile_pattern(None)))
    assert text.feed(b"9") is None and text.buffer
    begin = text.restart(lines, 5)  # inside "22.0": the line after it
    assert begin == 9 and text.in_sync and not text.buffer
    assert text.feed(lines[begin:]) == 3.0 and text.bad_bytes == 0
    assert text.restart(lines, 4) == 4 and text.in_sync  # already at a line start
    assert text.restart(b"12345", 2) == 2 and not text.in_sync
