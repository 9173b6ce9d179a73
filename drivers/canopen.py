"""The few CANopen (CiA 301) messages gpcd speaks, and SocketCAN error frames, as pure codecs.

A position TPDO from the drive or encoder, an RPDO setpoint to the drive, SYNC, NMT start and the
heartbeat. That is a handful of fixed layouts, so a few ``struct`` calls over python-can earn
their place better than the ``canopen`` package's object dictionary machinery. Error frames are
decoded as the Linux kernel writes them (``linux/can/error.h``).
"""

from __future__ import annotations

import struct

TPDO1 = 0x180
"""COB-ID base of the first transmit PDO (device → host): + node id."""
RPDO1 = 0x200
"""COB-ID base of the first receive PDO (host → device): + node id."""
HEARTBEAT = 0x700
"""COB-ID base of the heartbeat / boot-up message: + node id."""
SYNC = 0x080
"""COB-ID of SYNC."""
NMT = 0x000
"""COB-ID of NMT commands."""

NMT_START = 0x01
"""NMT command: start remote node (→ operational)."""
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
OPERATIONAL = 0x05

INT_TYPES = {"int16": "<h", "int32": "<i", "uint32": "<I"}
"""Field type name → struct format (CANopen is little-endian)."""


def encode_int(value: int, type_: str, offset: int = 0) -> bytes:
    """PDO data with ``value`` at byte ``offset`` (zeros before it); raises ValueError if the
    value does not fit."""
    code = INT_TYPES[type_]
    data = bytearray(offset + struct.calcsize(code))
    try:
        struct.pack_into(code, data, offset, value)
    except struct.error as exc:
        raise ValueError(f"{value} does not fit {type_}: {exc}") from None
    return bytes(data)


def decode_int(data: bytes | bytearray, type_: str, offset: int = 0) -> int | None:
    """The integer of ``type_`` at ``offset``, or None when the PDO is too short."""
    code = INT_TYPES[type_]
    if len(data) < offset + struct.calcsize(code):
        return None
    value: int = struct.unpack_from(code, data, offset)[0]
    return value


def pack_int_into(buffer: bytearray, value: int, type_: str, offset: int = 0) -> None:
    """Write ``value`` into a preallocated PDO buffer (the motor's per-cycle path)."""
    struct.pack_into(INT_TYPES[type_], buffer, offset, value)


def int_range(type_: str) -> tuple[int, int]:
    """The smallest and largest value of ``type_``."""
    bits = struct.calcsize(INT_TYPES[type_]) * 8
    if type_.startswith("u"):
        return 0, (1 << bits) - 1
    return -(1 << (bits - 1)), (1 << (bits - 1)) - 1


def encode_heartbeat(state: int) -> bytes:
    """The heartbeat of a node in NMT ``state`` (boot-up is state 0)."""
    return bytes((state & 0x7F,))


def decode_heartbeat(data: bytes | bytearray) -> int | None:
    """The NMT state of a heartbeat (the toggle bit dropped), or None if it is not one byte."""
    if len(data) != 1:
        return None
    return data[0] & 0x7F


def encode_nmt(command: int, node_id: int) -> bytes:
    """An NMT command to ``node_id`` (0: every node)."""
    return bytes((command, node_id))


# linux/can/error.h: classes in the CAN id of an error frame, controller status in data[1].
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

ERROR_OTHER, ERROR_ACTIVE, ERROR_WARNING, ERROR_PASSIVE, ERROR_BUS_OFF = range(5)
"""What an error frame says of the controller's state; ERROR_OTHER: nothing (a bus error)."""


def decode_error_frame(can_id: int, data: bytes | bytearray) -> int:
    """The controller state an error frame reports: one of the ``ERROR_*`` constants."""
    if can_id & CAN_ERR_BUSOFF:
        return ERROR_BUS_OFF
    status = data[1] if len(data) > 1 else 0
    if can_id & CAN_ERR_CRTL:
        if status & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            return ERROR_PASSIVE
        if status & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            return ERROR_WARNING
        if status & CAN_ERR_CRTL_ACTIVE:
            return ERROR_ACTIVE
    if can_id & CAN_ERR_RESTARTED:
        return ERROR_ACTIVE
    return ERROR_OTHER


def encode_error_frame(state: int) -> tuple[int, bytes]:
    """(CAN id, data) of the error frame the kernel sends on entering ``state``."""
    data = bytearray(8)
    if state == ERROR_BUS_OFF:
        return CAN_ERR_BUSOFF, bytes(data)
    if state == ERROR_ACTIVE:
        data[1] = CAN_ERR_CRTL_ACTIVE
    elif state == ERROR_WARNING:
        data[1] = CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING
    elif state == ERROR_PASSIVE:
        data[1] = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
    else:
        raise ValueError(f"no error frame for state {state}")
    return CAN_ERR_CRTL, bytes(data)
