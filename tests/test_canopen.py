"""drivers.canopen, byte-exact: PDO fields, NMT, heartbeat and SocketCAN error frames."""

from __future__ import annotations

import pytest

from drivers import canopen


def test_canopen_pdo_codecs_byte_exact() -> None:
    assert canopen.encode_int(-2, "int32") == b"\xfe\xff\xff\xff"
    assert canopen.encode_int(0x01020304, "uint32", offset=2) == b"\x00\x00\x04\x03\x02\x01"
    assert canopen.encode_int(-1000, "int16") == b"\x18\xfc"
    assert canopen.decode_int(b"\x00\x00\x04\x03\x02\x01", "uint32", 2) == 0x01020304
    assert canopen.decode_int(b"\xfe\xff\xff\xff\x00", "int32") == -2
    assert canopen.decode_int(b"\xfe\xff\xff", "int32") is None
    buf = bytearray(4)
    canopen.pack_int_into(buf, -1000, "int16", 2)
    assert buf == b"\x00\x00\x18\xfc"
    assert canopen.int_range("int16") == (-32768, 32767)
    assert canopen.int_range("uint32") == (0, 2**32 - 1)
    with pytest.raises(ValueError):
        canopen.encode_int(40000, "int16")


def test_canopen_nmt_and_heartbeat() -> None:
    assert canopen.encode_nmt(canopen.NMT_START, 5) == b"\x01\x05"
    assert canopen.encode_heartbeat(canopen.OPERATIONAL) == b"\x05"
    assert canopen.decode_heartbeat(b"\x85") == 0x05  # the node-guarding toggle bit is dropped
    assert canopen.decode_heartbeat(b"\x7f") == 0x7F
    assert canopen.decode_heartbeat(b"") is None


def test_error_frames_as_the_kernel_writes_them() -> None:
    # linux/can/error.h: CAN_ERR_BUSOFF 0x40; CAN_ERR_CRTL 0x04 with data[1] the status.
    assert canopen.decode_error_frame(0x40, bytes(8)) == canopen.ERROR_BUS_OFF
    assert canopen.decode_error_frame(0x04, b"\x00\x10" + bytes(6)) == canopen.ERROR_PASSIVE
    assert canopen.decode_error_frame(0x04, b"\x00\x20" + bytes(6)) == canopen.ERROR_PASSIVE
    assert canopen.decode_error_frame(0x04, b"\x00\x08" + bytes(6)) == canopen.ERROR_WARNING
    assert canopen.decode_error_frame(0x04, b"\x00\x40" + bytes(6)) == canopen.ERROR_ACTIVE
    assert canopen.decode_error_frame(0x100, bytes(8)) == canopen.ERROR_ACTIVE
    assert canopen.decode_error_frame(0x08, bytes(8)) == canopen.ERROR_OTHER  # protocol error
    for state in (canopen.ERROR_BUS_OFF, canopen.ERROR_PASSIVE, canopen.ERROR_WARNING,
                  canopen.ERROR_ACTIVE):
        assert canopen.decode_error_frame(*canopen.encode_error_frame(state)) == state
