"""``kind: can`` wheel encoder: the position in a CANopen TPDO (python-can).

The TPDO (default COB-ID 0x180 + node_id) carries the position at byte ``offset``: an EPOS
drive's 0x6064 "position actual value" (``type: int32``) or a CiA 406 encoder's 0x6004
(``type: uint32``, wrapping at its total measuring range 0x6002: ``range`` counts). Either is
unwrapped by the shortest signed difference.

``sync: true`` makes the host the SYNC producer at the control period, for a drive whose TPDO is
synchronous (transmission type 1: it samples the position at each SYNC and sends it). Each poll
first drains the bus, then sends SYNC, in that order: the answer to cycle k's SYNC is read by the
drain of cycle k + 1 (or by the motor's drain after its write in cycle k, whichever comes first
— it makes no difference), and is stamped with the time cycle k's SYNC was sent, which is when
the drive sampled it. So the stamps are spaced exactly as the SYNCs, the value is one period old
and its stamp says so. An answer later than the next SYNC would be stamped one period too late.
SYNC goes on after a fault, so that a drive applying its RPDO at SYNC receives the zero.

Without ``sync`` (an asynchronous TPDO, sent on the drive's event timer) a position is stamped on
arrival with the loop's clock, not python-can's wall-clock stamps. The node's heartbeat (0x700 +
node_id; enable the drive's producer, object 0x1017) is watched; its loss is a fault.
"""

from __future__ import annotations

import math

import can

from drivers.base import NOTHING, DriverContext, Sample, WheelEncoder
from drivers.canbus import CanLink, HeartbeatWatch, link_options
from drivers.canopen import HEARTBEAT, NMT, NMT_START, TPDO1, decode_int, encode_nmt
from drivers.unwrap import Unwrapper
from gpcd.configreader import Section


class CanEncoder(WheelEncoder):
    """θ2 = sign × 2π × unwrapped position / counts_per_rev [rad]."""

    def __init__(self, link: CanLink, node_id: int, counts_per_rev: float, *, sign: int = 1,
                 cob_id: int | None = None, offset: int = 0, type_: str = "int32",
                 range_counts: int = 1 << 32, sync: bool = False,
                 heartbeat_timeout_s: float = 0.5, nmt_start: bool = False) -> None:
        super().__init__()
        self.link = link
        self.node_id = node_id
        self.cob_id = TPDO1 + node_id if cob_id is None else cob_id
        self.offset = offset
        self.type = type_
        self.rad_per_count = sign * 2.0 * math.pi / counts_per_rev
        self.unwrapper = Unwrapper(range_counts)
        self.range_counts = range_counts
        self.sync = sync
        if sync:
            link.produces_sync = True
        self.nmt_start = nmt_start
        self.heartbeat = HeartbeatWatch(node_id, round(heartbeat_timeout_s * 1e9), link.clock)
        self.value = 0.0
        self.stamp_ns = NOTHING
        """The newest position [rad] and its stamp [ns], NOTHING once polled."""
        link.subscribe(self.cob_id, self._on_pdo)
        link.subscribe(HEARTBEAT + node_id, self.heartbeat.on_message)

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> CanEncoder:
        link = link_options(options, ctx)
        node_id = options.integer("node_id", 1, minval=1, maxval=127)
        type_ = options.choice("type", "int32", ("int32", "uint32"))
        range_counts = options.integer("range", 1 << 32, minval=2, maxval=1 << 32)
        if type_ == "int32" and range_counts != 1 << 32:
            raise options.error("range", "applies to type uint32 (a CiA 406 encoder's total "
                                "measuring range); an int32 position wraps at 2^32")
        return cls(link, node_id, options.number("counts_per_rev", 2000.0, above=0.0),
                   sign=options.sign("sign"),
                   cob_id=options.optional_integer("cob_id", minval=1, maxval=0x7FF),
                   offset=options.integer("offset", 0, minval=0, maxval=4),
                   type_=type_, range_counts=range_counts,
                   sync=options.boolean("sync", False),
                   heartbeat_timeout_s=options.number("heartbeat_timeout_s", 0.5, minval=0.0),
                   nmt_start=options.boolean("nmt_start", False))

    def open(self) -> None:
        self.link.open()
        if self.nmt_start:
            self.link.send(can.Message(arbitration_id=NMT, is_extended_id=False,
                                       data=encode_nmt(NMT_START, self.node_id)))
        self.heartbeat.start()

    def close(self) -> None:
        self.link.close()

    def _on_pdo(self, msg: can.Message, now_ns: int) -> None:
        if msg.is_remote_frame:
            return
        raw = decode_int(msg.data, self.type, self.offset)
        if raw is None:
            self.bad_bytes += 1
            return
        if self.type == "uint32" and raw >= self.range_counts:
            self.bad_bytes += 1  # beyond the measuring range: not a position
            return
        self.value = self.unwrapper.update(raw) * self.rad_per_count
        # Synchronous: sampled at the SYNC it answers, whenever the drain picked it up.
        sync_ns = self.link.sync_ns
        self.stamp_ns = sync_ns if self.sync and sync_ns else now_ns

    def poll(self) -> Sample | None:
        """Drain the bus and send SYNC, faulted or not (a drive applying its RPDO at SYNC must
        receive the zero), then the template's guarded read."""
        link = self.link
        link.pump()
        if self.sync:
            link.send_sync()
        return super().poll()

    def _read(self, sample: Sample) -> int:
        link = self.link
        reason = link.fault_reason or self.heartbeat.check(link.clock())
        if reason is not None:
            self.fault_reason = reason
            return NOTHING
        stamp_ns = self.stamp_ns
        if stamp_ns != NOTHING:
            sample.value = self.value
            self.stamp_ns = NOTHING
        return stamp_ns

    @property
    def warning(self) -> str | None:
        """The bus's error-passive or error-warning state, while it lasts."""
        return self.link.warning

    def counters(self) -> dict[str, int]:
        return {"samples": self.samples, "bad_bytes": self.bad_bytes,
                "heartbeats": self.heartbeat.beats, **self.link.counters()}
