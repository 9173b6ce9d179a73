"""``kind: can`` encoder and motor on python-can's in-process ``virtual`` bus.

The virtual bus has no controller, so no error states: bus-off and error-passive are injected as
the error frames SocketCAN delivers (``drivers.canopen.encode_error_frame``), and a vanished
interface as a bus whose receive raises.
"""

from __future__ import annotations

import math
import random
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest
from drivertools import make

from drivers import canopen
from drivers.base import NOTHING
from drivers.can_encoder import CanEncoder
from drivers.can_motor import CanMotor
from gpcd.config import Config, DriversConfig, DriverSpec, MotorConfig
from gpcd.configreader import ConfigError
from gpcd.estimator import DifferenceChannel
from gpcd.runtime.clock import VirtualClock

NODE = 3


@pytest.fixture
def channel() -> str:
    return f"gpcd-test-{uuid.uuid4().hex}"


@pytest.fixture
def node(channel: str) -> Iterator[can.BusABC]:
    """The drive's end of the bus."""
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def can_options(channel: str, **options: Any) -> dict[str, Any]:
    return {"interface": "virtual", "channel": channel, "node_id": NODE, **options}


def send(bus: can.BusABC, cob_id: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))


def position(bus: can.BusABC, count: int, type_: str = "int32", offset: int = 0) -> None:
    send(bus, canopen.TPDO1 + NODE, canopen.encode_int(count, type_, offset))


def heartbeat(bus: can.BusABC, state: int = canopen.OPERATIONAL) -> None:
    send(bus, canopen.HEARTBEAT + NODE, canopen.encode_heartbeat(state))


def error_frame(bus: can.BusABC, state: int) -> None:
    can_id, data = canopen.encode_error_frame(state)
    bus.send(can.Message(arbitration_id=can_id, data=data, is_error_frame=True,
                         is_extended_id=False))


def encoder(channel: str, clock: VirtualClock, shared: dict[str, Any] | None = None,
            **options: Any) -> CanEncoder:
    drv = make("encoder", "can", can_options(channel, counts_per_rev=4000, **options),
               clock=clock, shared=shared)
    assert isinstance(drv, CanEncoder)
    return drv


def motor(channel: str, clock: VirtualClock, shared: dict[str, Any] | None = None, sign: int = 1,
          **options: Any) -> CanMotor:
    config = Config(motor=MotorConfig(sign=sign))
    drv = make("motor", "can", can_options(channel, **options), clock=clock, shared=shared,
               config=config)
    assert isinstance(drv, CanMotor)
    return drv


def test_position_pdo_unwrapped_and_restamped(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock(7_000)
    with encoder(channel, clock) as drv:
        assert drv.poll() is None  # nothing yet: no sample, no fault
        position(node, 2**31 - 100)
        position(node, 2**31 - 10)
        s = drv.poll()
        assert s is not None and s.stamp_ns == 7_000  # the loop's clock, not wall time
        base = s.value
        assert drv.poll() is None  # nothing new since
        position(node, -(2**31) + 90)  # int32 overflow: +100 counts
        clock.advance(10_000_000)
        heartbeat(node)
        s = drv.poll()
        assert s is not None and s.stamp_ns == 7_000 + 10_000_000
        assert s.value - base == pytest.approx(100 * 2 * math.pi / 4000)
        assert drv.fault_reason is None


def test_the_queue_since_open_is_discarded_at_the_first_poll(channel: str,
                                                            node: can.BusABC) -> None:
    clock = VirtualClock(1_000)
    with encoder(channel, clock) as drv:
        # Queued between open and the first cycle, more than one poll drains: old positions
        # that would each be stamped "now". An error frame among them still counts.
        for count in range(600):
            position(node, count)
        error_frame(node, canopen.ERROR_PASSIVE)
        clock.advance(1_000)
        assert drv.poll() is None
        assert drv.counters()["stale"] == 600 and drv.warning is not None
        position(node, 2000)
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(2000 * 2 * math.pi / 4000)
        assert drv.poll() is None  # discarded once, not at every poll
        position(node, 2001)
        assert drv.poll() is not None and drv.counters()["stale"] == 600


def test_cia406_encoder_wraps_at_its_measuring_range(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with encoder(channel, clock, type="uint32", range=1 << 12, offset=2, sign=-1) as drv:
        assert drv.poll() is None  # the first poll discards what queued since open
        position(node, 4000, "uint32", 2)
        s = drv.poll()
        assert s is not None
        base = s.value
        position(node, 50, "uint32", 2)  # through the top of a 12-bit range: +146 counts
        s = drv.poll()
        assert s is not None and s.value - base == pytest.approx(-146 * 2 * math.pi / 4000)
        position(node, 5000, "uint32", 2)  # beyond the range: not a position
        send(node, canopen.TPDO1 + NODE, b"\x00\x01")  # too short
        assert drv.poll() is None
        assert drv.bad_bytes == 2


def test_extended_id_frames_are_not_canopen(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with encoder(channel, clock, heartbeat_timeout_s=0.1) as drv:
        assert drv.poll() is None  # the first poll discards what queued since open
        position(node, 1000)
        s = drv.poll()
        assert s is not None
        base = s.value
        # Another protocol's 29-bit frames whose IDs look like our TPDO and heartbeat.
        for cob_id, data in ((canopen.TPDO1 + NODE, canopen.encode_int(5000, "int32")),
                             (canopen.HEARTBEAT + NODE, canopen.encode_heartbeat(0x00))):
            node.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=True))
        assert drv.poll() is None
        assert drv.heartbeat.beats == 0 and drv.fault_reason is None
        assert drv.counters()["foreign"] == 2
        position(node, 1001)
        s = drv.poll()
        assert s is not None and s.value - base == pytest.approx(2 * math.pi / 4000)


def test_heartbeat_loss_is_a_fault(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with encoder(channel, clock, heartbeat_timeout_s=0.1) as drv:
        for _ in range(30):  # 0.3 s with a beat every 50 ms
            clock.advance(10_000_000)
            if clock() % 50_000_000 == 0:
                heartbeat(node)
            position(node, 1)
            drv.poll()
        assert drv.fault_reason is None and drv.heartbeat.beats == 6
        for _ in range(11):
            clock.advance(10_000_000)
            position(node, 1)
            drv.poll()
        assert drv.fault_reason is not None and "no heartbeat" in drv.fault_reason
        assert drv.poll() is None


@pytest.mark.parametrize("state,words", [(canopen.OPERATIONAL + 0x7A, "pre-operational"),
                                         (0x04, "stopped"), (0x00, "rebooted")])
def test_node_leaving_operational_is_a_fault(channel: str, node: can.BusABC, state: int,
                                             words: str) -> None:
    clock = VirtualClock()
    with encoder(channel, clock) as drv:
        assert drv.poll() is None  # the first poll discards what queued since open
        heartbeat(node)
        drv.poll()
        assert drv.fault_reason is None
        heartbeat(node, state)
        drv.poll()
        assert drv.fault_reason is not None and words in drv.fault_reason


def test_bus_off_faults_every_driver_on_the_link(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    shared: dict[str, Any] = {}
    enc = encoder(channel, clock, shared)
    mot = motor(channel, clock, shared, torque_constant_nm_per_a=0.05)
    assert enc.link is mot.link  # one bus for both
    with enc, mot:
        assert enc.poll() is None  # the first poll discards what queued since open
        heartbeat(node)
        position(node, 5)
        assert enc.poll() is not None
        error_frame(node, canopen.ERROR_BUS_OFF)
        assert enc.poll() is None
        mot.write(0.0)
        for drv in (enc, mot):
            assert drv.fault_reason is not None and "bus-off" in drv.fault_reason


def test_error_passive_is_a_warning_not_a_fault(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with encoder(channel, clock) as drv:
        assert drv.poll() is None  # the first poll discards what queued since open
        heartbeat(node)
        error_frame(node, canopen.ERROR_PASSIVE)
        position(node, 9)
        assert drv.poll() is not None
        assert drv.fault_reason is None
        assert drv.warning is not None and "error-passive" in drv.warning
        counters = drv.counters()
        assert counters["error_frames"] == 1 and counters["error_passive"] == 1
        error_frame(node, canopen.ERROR_ACTIVE)
        drv.poll()
        assert drv.warning is None and drv.fault_reason is None


def test_a_motor_alone_on_its_bus_reports_error_passive(channel: str, node: can.BusABC) -> None:
    """The motor's ``warning`` is its link's: a motor without a CAN encoder still shows it."""
    with motor(channel, VirtualClock(), torque_constant_nm_per_a=0.05) as mot:
        heartbeat(node)
        error_frame(node, canopen.ERROR_PASSIVE)
        mot.write(0.0)  # sends, then drains the bus
        assert mot.fault_reason is None
        assert mot.warning is not None and "error-passive" in mot.warning
        error_frame(node, canopen.ERROR_ACTIVE)
        mot.write(0.0)
        assert mot.warning is None


def test_vanished_interface_is_a_fault(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with encoder(channel, clock) as drv:
        assert drv.link.bus is not None
        drv.link.bus.shutdown()  # recv now raises CanOperationError, as a downed interface does
        assert drv.poll() is None
        assert drv.fault_reason is not None and channel in drv.fault_reason


def test_sync_producer_and_nmt_start(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with encoder(channel, clock, sync=True, nmt_start=True) as drv:
        nmt = node.recv(1.0)
        assert nmt is not None and nmt.arbitration_id == canopen.NMT
        assert bytes(nmt.data) == bytes((canopen.NMT_START, NODE))
        for _ in range(3):
            drv.poll()
        syncs = [m for m in iter(lambda: node.recv(0.01), None)]
        assert [(m.arbitration_id, len(m.data)) for m in syncs] == [(canopen.SYNC, 0)] * 3
        assert drv.counters()["syncs"] == 3


def test_sync_tpdo_is_stamped_with_its_sync_whichever_drain_reads_it(
        channel: str, node: can.BusABC) -> None:
    """Issue 8 item 1: the drive samples at SYNC; its answer arrives before the motor's write
    (read by the motor's drain) or after it (read by the next poll's). Either way the stamp is
    the SYNC's, so the wheel rate differentiated from the stamps is the true one."""
    clock = VirtualClock(10**9)
    shared: dict[str, Any] = {}
    enc = encoder(channel, clock, shared, sync=True, heartbeat_timeout_s=0)
    mot = motor(channel, clock, shared, torque_constant_nm_per_a=0.05, heartbeat_timeout_s=0)
    rate_rad_s = 40.0
    counts_per_rad = 4000 / (2 * math.pi)
    rng = random.Random(8)
    wheel = DifferenceChannel()
    rates, stamps, sync_times, drains = [], [], [], {"motor": 0, "poll": 0}
    with enc, mot:
        for k in range(300):
            clock.advance(10_000_000 + rng.randint(-300_000, 300_000))  # the loop's wake jitter
            sample = enc.poll()  # drain, then SYNC
            wheel.update(sample)
            if sample is not None:
                stamps.append(sample.stamp_ns)
                if k > 2:
                    rates.append(wheel.rate)
            sync = node.recv(1.0)
            assert sync is not None and sync.arbitration_id == canopen.SYNC
            sync_times.append(clock())
            counts = round(rate_rad_s * clock() * 1e-9 * counts_per_rad)  # sampled at SYNC
            clock.advance(rng.randint(50_000, 2_000_000))  # the controller's work
            early = rng.random() < 0.5
            if early:
                position(node, counts)
            fresh_before = enc.stamp_ns != NOTHING
            mot.write(0.0)  # sends the RPDO, then drains
            if early:
                fresh = enc.stamp_ns != NOTHING
                drains["motor" if fresh and not fresh_before else "poll"] += 1
            else:
                position(node, counts)
                drains["poll"] += 1
            rpdo(node)
    assert drains["motor"] > 100 and drains["poll"] > 100  # both drains read answers
    assert len(rates) > 290
    # One count in 10 ms is 0.16 rad/s: every rate within two counts of the truth, no spike.
    assert max(abs(r - rate_rad_s) for r in rates) < 0.4
    assert stamps == sync_times[:len(stamps)]  # each answer stamped with its SYNC's time


class SyncDrive:
    """A drive's RPDO with transmission type 1 (CiA 301): a setpoint received is applied at the
    next SYNC, never before."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.pending: int | None = None
        self.applied = 0

    def serve(self) -> int:
        """Handle what arrived; the applied setpoint [mA]."""
        while (msg := self.bus.recv(0.0)) is not None:
            if msg.arbitration_id == canopen.RPDO1 + NODE:
                self.pending = canopen.decode_int(msg.data, "int16")
            elif msg.arbitration_id == canopen.SYNC and self.pending is not None:
                self.applied, self.pending = self.pending, None
        return self.applied


def sync_pair(channel: str, clock: VirtualClock, **options: Any) -> tuple[CanEncoder, CanMotor]:
    shared: dict[str, Any] = {}
    return (encoder(channel, clock, shared, sync=True, **options),
            motor(channel, clock, shared, torque_constant_nm_per_a=0.05, **options))


def test_zero_reaches_a_drive_that_applies_setpoints_at_sync(channel: str,
                                                             node: can.BusABC) -> None:
    """Issue 8 item 2: no cycle follows the exit path's zero, so zero() sends the SYNC."""
    clock = VirtualClock(10**9)
    drive = SyncDrive(node)
    enc, mot = sync_pair(channel, clock, heartbeat_timeout_s=0)
    with enc, mot:
        for _ in range(3):
            clock.advance(10_000_000)
            enc.poll()
            mot.write(0.2)
        assert drive.serve() == 4000  # applied at the SYNC after the first write
        mot.zero()
        assert drive.serve() == 0
        assert not mot.zero_failed


def test_a_motor_built_alone_knows_its_link_produces_sync(channel: str,
                                                          node: can.BusABC) -> None:
    """``gpcd zero`` builds the motor only: the config's encoder says the drive needs SYNC."""
    clock = VirtualClock(10**9)
    drive = SyncDrive(node)
    config = Config(drivers=DriversConfig(encoder=DriverSpec(
        "can", can_options(channel, counts_per_rev=4000, sync=True), key="drivers.encoder")))
    mot = make("motor", "can", can_options(channel, torque_constant_nm_per_a=0.05),
               clock=clock, config=config)
    assert isinstance(mot, CanMotor) and mot.link.produces_sync
    drive.applied = -700  # left by a daemon that was killed
    with mot:
        mot.zero()
    assert drive.serve() == 0
    other = Config(drivers=DriversConfig(encoder=DriverSpec(
        "can", {**can_options(channel + "-x", sync=True)}, key="drivers.encoder")))
    alone = make("motor", "can", can_options(channel, torque_constant_nm_per_a=0.05),
                 clock=clock, config=other)
    assert isinstance(alone, CanMotor) and not alone.link.produces_sync  # another bus's SYNC


def test_after_a_heartbeat_fault_the_zero_is_applied_and_not_a_failed_write(
        channel: str, node: can.BusABC) -> None:
    """The encoder keeps producing SYNC in a fault, so the fault cycle's zero is applied at the
    next cycle; the motor's fault is the heartbeat, and its zero did not fail (item 3)."""
    clock = VirtualClock(10**9)
    drive = SyncDrive(node)
    enc, mot = sync_pair(channel, clock, heartbeat_timeout_s=0.05)
    with enc, mot:
        for k in range(12):
            clock.advance(10_000_000)
            if k < 3:
                heartbeat(node)
            enc.poll()
            faulted = enc.fault_reason is not None or mot.fault_reason is not None
            mot.write(0.0 if faulted else 0.2)  # as the loop: zero from the fault's cycle on
        assert enc.fault_reason is not None and "heartbeat" in enc.fault_reason
        assert mot.fault_reason is not None and "heartbeat" in mot.fault_reason
        assert drive.serve() == 0
        mot.zero()  # the exit path
        assert drive.serve() == 0
        assert not mot.zero_failed  # a sticky heartbeat fault, not a zero that failed


def test_zero_failed_only_when_the_zero_could_not_be_sent(channel: str, node: can.BusABC,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    clock = VirtualClock(10**9)
    enc, mot = sync_pair(channel, clock, heartbeat_timeout_s=0)
    with enc, mot:
        mot.zero()
        assert not mot.zero_failed
        assert mot.link.bus is not None
        real_send = mot.link.bus.send

        def refuse(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full")

        monkeypatch.setattr(mot.link.bus, "send", refuse)
        mot.write(0.1)
        assert not mot.zero_failed  # not a zero
        mot.zero()
        assert mot.zero_failed and mot.fault_reason is None  # two failures: not yet a fault
        monkeypatch.setattr(mot.link.bus, "send", real_send)
        mot.write(0.0)
        monkeypatch.setattr(mot.link.bus, "send", lambda msg, timeout=None: (
            real_send(msg, timeout) if msg.arbitration_id != canopen.SYNC else refuse(msg)))
        mot.zero()
        assert mot.zero_failed  # the RPDO went, its SYNC did not: not applied


def rpdo(node: can.BusABC) -> can.Message:
    msg = node.recv(1.0)
    assert msg is not None and msg.arbitration_id == canopen.RPDO1 + NODE
    return msg


def test_motor_current_mode_setpoints_byte_exact(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with motor(channel, clock, sign=-1, torque_constant_nm_per_a=0.05) as drv:
        drv.write(0.1)  # 2 A, reversed by motor.sign
        assert bytes(rpdo(node).data) == canopen.encode_int(-2000, "int16")
        drv.write(1e6)  # clamped to the field, never wrapped
        assert bytes(rpdo(node).data) == canopen.encode_int(-32768, "int16")
        drv.zero()
        assert bytes(rpdo(node).data) == b"\x00\x00"
        drv.write(float("nan"))
        assert bytes(rpdo(node).data) == b"\x00\x00"
        for torque in (float("inf"), float("-inf")):
            drv.write(torque)  # never raises in the loop
            assert bytes(rpdo(node).data) == b"\x00\x00"
        drv.write(1e308)  # finite, but its milliamperes overflow to inf
        assert bytes(rpdo(node).data) == canopen.encode_int(-32768, "int16")
        assert drv.setpoint(-1e308) == 32767


def test_motor_torque_mode_int32_at_offset(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with motor(channel, clock, mode="torque", rated_torque_nm=0.4, type="int32", offset=2,
               cob_id=0x301) as drv:
        drv.write(-0.1)  # −250 ‰ of rated
        msg = node.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x301
        assert bytes(msg.data) == b"\x00\x00" + canopen.encode_int(-250, "int32")


def test_motor_send_failures_become_a_fault(channel: str, node: can.BusABC,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    clock = VirtualClock()
    with motor(channel, clock, torque_constant_nm_per_a=0.05, heartbeat_timeout_s=0) as drv:
        assert drv.link.bus is not None

        def full(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full")

        monkeypatch.setattr(drv.link.bus, "send", full)
        drv.write(0.1)
        drv.write(0.1)
        assert drv.fault_reason is None  # a full queue for a moment is not yet a dead bus
        drv.write(0.1)
        assert drv.fault_reason is not None and "Transmit buffer full" in drv.fault_reason


def test_motor_watches_its_heartbeat(channel: str, node: can.BusABC) -> None:
    clock = VirtualClock()
    with motor(channel, clock, torque_constant_nm_per_a=0.05, heartbeat_timeout_s=0.05) as drv:
        heartbeat(node)
        drv.write(0.0)
        clock.advance(40_000_000)
        drv.write(0.0)
        assert drv.fault_reason is None
        clock.advance(40_000_000)
        drv.write(0.0)
        assert drv.fault_reason is not None and "heartbeat" in drv.fault_reason


def test_option_errors(channel: str) -> None:
    clock = VirtualClock()
    cases = [(lambda: motor(channel, clock), "drivers.motor.torque_constant_nm_per_a"),
             (lambda: motor(channel, clock, mode="torque"), "drivers.motor.rated_torque_nm"),
             (lambda: encoder(channel, clock, range=1000), "drivers.encoder.range"),
             (lambda: encoder(channel, clock, node_id=128), "drivers.encoder.node_id"),
             (lambda: encoder(channel, clock, sink=1), "drivers.encoder.sink")]
    for build, key in cases:
        with pytest.raises(ConfigError) as info:
            build()
        assert info.value.key == key
