"""The drivers' per-cycle calls keep no memory: allocated blocks stay flat over 10⁴ cycles.

Each poll or write reads into or formats one short bytes object that is freed at once; nothing
accumulates (a list, a growing buffer, a cached message) cycle after cycle.
"""

from __future__ import annotations

import gc
import os
import select
import sys
import tty
import uuid
from collections.abc import Callable
from pathlib import Path

import can
from drivertools import make

from drivers import canopen
from drivers.frames import BinaryFormat, encode_binary

CYCLES = 10_000
SLACK_BLOCKS = 64
"""Blocks the interpreter's own caches may take during a run (free lists, interned ints)."""


def growth(cycle: Callable[[], object]) -> int:
    """Blocks still allocated after CYCLES calls of ``cycle``, after a warm-up."""
    for _ in range(1000):
        cycle()
    gc.collect()
    before = sys.getallocatedblocks()
    for _ in range(CYCLES):
        cycle()
    gc.collect()
    return sys.getallocatedblocks() - before


def test_counter_and_iio_dac(tmp_path: Path) -> None:
    (tmp_path / "count").write_text("65530\n")
    (tmp_path / "ceiling").write_text("65535\n")
    (tmp_path / "out_voltage0_raw").write_text("0\n")
    (tmp_path / "out_voltage0_scale").write_text("4.8828125\n")
    encoder = make("encoder", "counter", {"path": str(tmp_path / "count")})
    motor = make("motor", "iio-dac", {"path": str(tmp_path / "out_voltage0_raw"),
                                      "zero_raw": 2048})
    with encoder, motor:
        def cycle() -> None:
            encoder.poll()  # type: ignore[attr-defined]
            motor.write(0.1)  # type: ignore[attr-defined]

        assert growth(cycle) < SLACK_BLOCKS


def test_serial_with_a_streaming_sensor() -> None:
    """Every cycle the sensor sends one frame and two bytes of noise, and the poll comes once they
    are readable: the measure is of a driver that parses a frame each cycle, however fast or slow
    the pty hands the bytes over. Afterwards every byte sent is accounted for, exactly."""
    fmt = BinaryFormat(b"\x55\x53", 8, 2, "int16le", 0.01, "crc16-modbus")
    frame = encode_binary(fmt, 1.25) + b"\x00\x13"  # and two bytes of noise each time
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)  # a driver that stopped reading fails the test, not hangs it
    drv = make("inclinometer", "serial", {"port": os.ttyname(slave), "header": "55 53",
                                          "frame_length": 8, "field": {"offset": 2},
                                          "checksum": "crc16-modbus"})
    try:
        with drv:
            fd = drv.serial.fd  # type: ignore[attr-defined]

            def cycle() -> None:
                assert os.write(master, frame) == len(frame)
                select.select([fd], [], [], 1.0)
                drv.poll()  # type: ignore[attr-defined]

            assert growth(cycle) < SLACK_BLOCKS
            while select.select([fd], [], [], 0.2)[0]:  # the bytes of the last cycle, if late
                drv.poll()  # type: ignore[attr-defined]
            sent = 1000 + CYCLES
            assert drv.fault_reason is None
            held = len(drv.scanner.buffer)  # type: ignore[attr-defined]
            assert held < 2  # at most the last noise byte, until a header proves it is not one
            assert drv.counters()["frames"] == sent and drv.bad_bytes + held == 2 * sent
            assert drv.counters()["stale_bytes"] == 0
    finally:
        os.close(master)
        os.close(slave)


def test_can_encoder_and_motor() -> None:
    channel = f"gpcd-alloc-{uuid.uuid4().hex}"
    node = can.Bus(interface="virtual", channel=channel)
    shared: dict[str, object] = {}
    common = {"interface": "virtual", "channel": channel, "heartbeat_timeout_s": 0}
    encoder = make("encoder", "can", common, shared=shared)
    motor = make("motor", "can", {**common, "torque_constant_nm_per_a": 0.05}, shared=shared)
    position = can.Message(arbitration_id=canopen.TPDO1 + 1,
                           data=canopen.encode_int(5, "int32"), is_extended_id=False)
    try:
        with encoder, motor:
            encoder.poll()  # type: ignore[attr-defined]  # discards what queued since open

            def cycle() -> None:
                node.send(position)
                encoder.poll()  # type: ignore[attr-defined]
                motor.write(0.1)  # type: ignore[attr-defined]
                node.recv(0.0)

            assert growth(cycle) < SLACK_BLOCKS
            assert encoder.counters()["samples"] == CYCLES + 1000
    finally:
        node.shutdown()
