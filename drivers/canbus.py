"""One python-can bus per (interface, channel), shared by the CAN drivers built together.

The encoder and the motor usually sit on one bus (often one drive): they share a :class:`CanLink`
through ``DriverContext.shared``, so an interface that allows one handle per channel works and
every received message is seen once. Each driver's poll or write drains the receive queue
without waiting (:meth:`CanLink.pump`) and hands each message to the handlers registered for its
COB-ID, with its arrival time. Which drain picks a message up depends on when it arrived, so
nothing may depend on it: a synchronous TPDO is stamped with the time of the SYNC it answers
(:attr:`CanLink.sync_ns`), not with its arrival. No CAN filters are set: interfaces that
filter in software would end a ``recv(0)`` drain at the first message filtered out. Error
frames are counted; error-passive is a warning, bus-off a fault of every driver on the link.

How bus-off reaches us: SocketCAN reports controller state changes as error frames (python-can's
socketcan bus subscribes to all error classes), which :func:`drivers.canopen.decode_error_frame`
reads; a send that keeps failing (a full transmit queue: nobody acknowledges) and a receive
that raises (the interface went down) are faults too. The virtual bus of the tests has no error
states, so the tests send the kernel's error frames onto it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import can

from drivers.base import Clock, DriverContext, DriverError
from drivers.canopen import (
    ERROR_ACTIVE,
    ERROR_BUS_OFF,
    ERROR_PASSIVE,
    ERROR_WARNING,
    NMT_STATES,
    OPERATIONAL,
    SYNC,
    decode_error_frame,
    decode_heartbeat,
)
from gpcd.configreader import Section

Handler = Callable[[can.Message, int], None]
"""Called with a received message and its arrival time [ns, the loop's clock]."""

MAX_MESSAGES = 256
"""Messages drained per pump at most, so a flooded bus cannot stall the loop."""

MAX_STALE_MESSAGES = 4096
"""Messages discarded at the first pump at most: what queued between open and the first cycle."""

MAX_SEND_FAILURES = 3
"""Consecutive failed sends before the link is a fault (one is a full queue, three a dead bus)."""

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "can0"


class CanLink:
    """A python-can bus opened by the first driver and shut by the last."""

    def __init__(self, interface: str, channel: str, bitrate: int | None, clock: Clock,
                 port: int | None = None) -> None:
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.port = port
        self.clock = clock
        self.bus: can.BusABC | None = None
        self.users = 0
        self.handlers: dict[int, list[Handler]] = {}
        self.fault_reason: str | None = None
        self.warning: str | None = None
        self.error_frames = 0
        self.error_passive = 0
        self.received = 0
        self.foreign = 0
        self.stale = 0
        self.fresh = False
        self.send_failures = 0
        self.consecutive_send_failures = 0
        self.produces_sync = False
        """This host is the link's SYNC producer (a CAN encoder with ``sync: true``)."""
        self.sync_ns = 0
        """When the last SYNC was sent [ns, the loop's clock]; 0 before the first."""
        self.syncs = 0
        self.sync_message = can.Message(arbitration_id=SYNC, data=b"", is_extended_id=False)

    @property
    def name(self) -> str:
        return f"{self.interface}:{self.channel}"

    def subscribe(self, cob_id: int, handler: Handler) -> None:
        self.handlers.setdefault(cob_id, []).append(handler)

    def open(self) -> None:
        if self.users == 0:
            kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel,
                                      "receive_own_messages": False}
            if self.bitrate is not None:
                kwargs["bitrate"] = self.bitrate
            if self.port is not None:
                kwargs["port"] = self.port
            try:
                self.bus = can.Bus(**kwargs)
            except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
                raise DriverError(f"cannot open CAN bus {self.name}: {exc}") from None
            self.fresh = True
        self.users += 1

    def close(self) -> None:
        if self.users == 0:
            return
        self.users -= 1
        if self.users == 0 and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def pump(self) -> None:
        """Drain what has arrived, without waiting, to the handlers."""
        bus = self.bus
        if bus is None or self.fault_reason is not None:
            return
        if self.fresh:
            self.fresh = False
            self._discard_queue(bus)
        handlers = self.handlers
        for _ in range(MAX_MESSAGES):
            msg = self._receive(bus)
            if msg is None:
                return
            now = self.clock()
            if msg.is_error_frame:
                self._error_frame(msg)
                if self.fault_reason is not None:
                    return
                continue
            if msg.is_extended_id:
                # CANopen uses 11-bit identifiers only: a 29-bit 0x181 or 0x703 on a shared
                # bus (J1939, a vendor protocol) is another protocol's frame, not our PDO.
                self.foreign += 1
                continue
            for handler in handlers.get(msg.arbitration_id, ()):
                handler(msg, now)

    def _discard_queue(self, bus: can.BusABC) -> None:
        """Drop the messages queued since open: drained a cap per cycle, each would be stamped
        "now" and corrupt the velocity estimate. Error frames still count (a bus-off is news)."""
        for _ in range(MAX_STALE_MESSAGES):
            msg = self._receive(bus)
            if msg is None:
                return
            if msg.is_error_frame:
                self._error_frame(msg)
            else:
                self.stale += 1

    def _receive(self, bus: can.BusABC) -> can.Message | None:
        """The next message arrived, without waiting, counted in ``received``; None when none
        has, or when the bus is lost (then :attr:`fault_reason` says so)."""
        try:
            msg = bus.recv(0.0)
        except (can.CanError, OSError) as exc:
            self.fault_reason = f"CAN bus {self.name} lost: {exc}"
            return None
        if msg is not None:
            self.received += 1
        return msg

    def _error_frame(self, msg: can.Message) -> None:
        self.error_frames += 1
        state = decode_error_frame(msg.arbitration_id, msg.data)
        if state == ERROR_BUS_OFF:
            self.fault_reason = f"CAN bus {self.name} is bus-off"
        elif state == ERROR_PASSIVE:
            self.error_passive += 1
            self.warning = f"CAN bus {self.name} is error-passive"
        elif state == ERROR_WARNING:
            self.warning = f"CAN bus {self.name} reached the error warning level"
        elif state == ERROR_ACTIVE:
            self.warning = None

    def send(self, msg: can.Message) -> bool:
        """Send without waiting; whether it was handed to the interface. Repeated failures make
        the link a fault."""
        bus = self.bus
        if bus is None:
            return False
        try:
            # Tried even after a fault: a zero setpoint may still get through.
            bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as exc:
            self.send_failures += 1
            self.consecutive_send_failures += 1
            if self.consecutive_send_failures >= MAX_SEND_FAILURES:
                self.fault_reason = (f"CAN bus {self.name}: {self.consecutive_send_failures} "
                                     f"sends failed in a row: {exc}")
            return False
        self.consecutive_send_failures = 0
        return True

    def send_sync(self) -> bool:
        """Send SYNC (COB-ID 0x080, no data) and note when: a drive samples its synchronous
        TPDOs and applies its synchronous RPDOs at SYNC. Whether it was sent."""
        self.sync_ns = self.clock()
        self.syncs += 1
        return self.send(self.sync_message)

    def counters(self) -> dict[str, int]:
        return {"received": self.received, "foreign": self.foreign, "stale": self.stale,
                "syncs": self.syncs,
                "error_frames": self.error_frames,
                "error_passive": self.error_passive, "send_failures": self.send_failures}


def link_options(options: Section, ctx: DriverContext) -> CanLink:
    """The link named by a CAN driver's ``interface``, ``channel``, ``bitrate`` and ``port``
    (python-can's ``udp_multicast`` only) keys, shared with the other CAN drivers of ``ctx``."""
    interface = options.string("interface", DEFAULT_INTERFACE)
    channel = options.string("channel", DEFAULT_CHANNEL)
    bitrate = options.optional_integer("bitrate", minval=10_000, maxval=1_000_000)
    port = options.optional_integer("port", minval=1, maxval=65535)
    key = f"can.link:{interface}:{channel}:{port}"
    link: CanLink | None = ctx.shared.get(key)
    if link is None:
        link = ctx.shared[key] = CanLink(interface, channel, bitrate, ctx.clock, port)
    elif bitrate is not None and link.bitrate is not None and bitrate != link.bitrate:
        raise options.error("bitrate", f"{bitrate} differs from the {link.bitrate} of another "
                            f"driver on {interface}:{channel}")
    elif link.bitrate is None:
        link.bitrate = bitrate
    return link


def encoder_produces_sync(ctx: DriverContext, link: CanLink) -> bool:
    """Whether the config's encoder is a CAN encoder on ``link`` with ``sync: true``: a motor
    built alone (``gpcd zero``) then knows its drive applies setpoints at SYNC."""
    spec = ctx.specs["encoder"]
    if spec.kind != "can" or spec.options.get("sync") is not True:
        return False
    opts = spec.options
    return (opts.get("interface", DEFAULT_INTERFACE), opts.get("channel", DEFAULT_CHANNEL),
            opts.get("port")) == (link.interface, link.channel, link.port)


class HeartbeatWatch:
    """The heartbeat of one node: its loss, a reboot or a fall out of operational is a fault."""

    def __init__(self, node_id: int, timeout_ns: int, clock: Clock) -> None:
        self.node_id = node_id
        self.timeout_ns = timeout_ns
        self.clock = clock
        self.last_ns = 0
        self.state = -1
        self.beats = 0
        self.fault_reason: str | None = None

    def start(self) -> None:
        """The silence is timed from now (the node has one timeout to send its first beat)."""
        self.last_ns = self.clock()

    def on_message(self, msg: can.Message, now_ns: int) -> None:
        state = decode_heartbeat(msg.data)
        if state is None:
            return
        self.last_ns = now_ns
        self.beats += 1
        previous, self.state = self.state, state
        if state == 0 and previous != -1:
            self.fault_reason = f"CAN node {self.node_id} rebooted (boot-up message)"
        elif previous == OPERATIONAL and state != OPERATIONAL:
            self.fault_reason = (f"CAN node {self.node_id} left operational for "
                                 f"{NMT_STATES.get(state, hex(state))}")

    def check(self, now_ns: int) -> str | None:
        """The fault reason, if any, at ``now_ns``."""
        silent_ns = now_ns - self.last_ns
        if self.fault_reason is None and self.timeout_ns and silent_ns > self.timeout_ns:
            self.fault_reason = (f"no heartbeat from CAN node {self.node_id} for "
                                 f"{silent_ns * 1e-9:.3f} s")
        return self.fault_reason
