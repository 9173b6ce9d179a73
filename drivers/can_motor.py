"""``kind: can`` motor output: the torque setpoint in a CANopen RPDO to a drive in current or
torque mode (python-can).

``mode: current`` sends milliamperes, torque / ``torque_constant_nm_per_a`` (an EPOS in current
mode); ``mode: torque`` sends per mille of ``rated_torque_nm`` (CiA 402 target torque 0x6071).
The RPDO (default COB-ID 0x200 + node_id) holds the setpoint at ``offset`` as ``type``, clamped to
the type's range. Configure the drive's own RPDO timeout (an EPOS's "RPDO timeout", a CiA 402
drive's heartbeat consumer) so that it stops the motor when this host dies: the host cannot
write zero after a SIGKILL or a kernel crash. The node's heartbeat is watched as the encoder's.

A drive whose RPDO is synchronous (transmission type 1) applies a setpoint at the next SYNC: the
next cycle's, from the encoder's poll. :meth:`CanMotor.zero` is followed by no cycle, so on a
link whose encoder produces SYNC it sends one itself after the zero setpoint.
:attr:`CanMotor.zero_failed` says whether that zero (and its SYNC) could be sent, apart from
:attr:`fault_reason`, which also holds a lost heartbeat or a bus-off.
"""

from __future__ import annotations

import math

import can

from drivers.base import DriverContext, MotorOutput
from drivers.canbus import CanLink, HeartbeatWatch, encoder_produces_sync, link_options
from drivers.canopen import HEARTBEAT, RPDO1, int_range, pack_int_into
from gpcd.configreader import Section


class CanMotor(MotorOutput):
    """Sends ``round(torque × sign × units_per_nm)`` in one preallocated RPDO per write."""

    def __init__(self, link: CanLink, node_id: int, units_per_nm: float, *, sign: int = 1,
                 cob_id: int | None = None, offset: int = 0, type_: str = "int16",
                 heartbeat_timeout_s: float = 0.5) -> None:
        self.link = link
        self.node_id = node_id
        self.units_per_nm = sign * units_per_nm
        self.offset = offset
        self.type = type_
        self.lo, self.hi = int_range(type_)
        size = 2 if type_ == "int16" else 4
        self.message = can.Message(arbitration_id=RPDO1 + node_id if cob_id is None else cob_id,
                                   data=bytearray(offset + size), is_extended_id=False)
        self.heartbeat = HeartbeatWatch(node_id, round(heartbeat_timeout_s * 1e9), link.clock)
        self.writes = 0
        self.last_setpoint = 0
        self.unsent_zero = False
        link.subscribe(HEARTBEAT + node_id, self.heartbeat.on_message)

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> CanMotor:
        link = link_options(options, ctx)
        if encoder_produces_sync(ctx, link):
            link.produces_sync = True  # known before the encoder is built, or when it never is
        mode = options.choice("mode", "current", ("current", "torque"))
        if mode == "current":
            if not options.has("torque_constant_nm_per_a"):
                raise options.error("torque_constant_nm_per_a", "is required with mode current "
                                    "(the motor's torque constant, N m per A)")
            units = 1000.0 / options.number("torque_constant_nm_per_a", 1.0, above=0.0)
        else:
            if not options.has("rated_torque_nm"):
                raise options.error("rated_torque_nm", "is required with mode torque "
                                    "(the drive's rated torque 0x6076, N m)")
            units = 1000.0 / options.number("rated_torque_nm", 1.0, above=0.0)
        return cls(link, options.integer("node_id", 1, minval=1, maxval=127), units,
                   sign=ctx.motor.sign,
                   cob_id=options.optional_integer("cob_id", minval=1, maxval=0x7FF),
                   offset=options.integer("offset", 0, minval=0, maxval=4),
                   type_=options.choice("type", "int16", ("int16", "int32")),
                   heartbeat_timeout_s=options.number("heartbeat_timeout_s", 0.5, minval=0.0))

    def open(self) -> None:
        self.link.open()
        self.heartbeat.start()

    def close(self) -> None:
        self.link.close()

    def setpoint(self, torque_nm: float) -> int:
        """The drive units (mA or ‰) for ``torque_nm``, clamped to the RPDO field."""
        if not math.isfinite(torque_nm):  # NaN or ±inf: a broken command, not a full-scale one
            return 0
        # Clamped as a float first: round() of a product that overflowed to ±inf raises.
        value = torque_nm * self.units_per_nm
        return self.lo if value <= self.lo else self.hi if value >= self.hi else round(value)

    def write(self, torque_nm: float) -> None:
        link = self.link
        value = self.setpoint(torque_nm)
        pack_int_into(self.message.data, value, self.type, self.offset)
        self.unsent_zero = not link.send(self.message) and value == 0
        self.last_setpoint = value
        self.writes += 1
        # The encoder usually drains the bus first; with a motor alone on its bus this does.
        link.pump()
        if self.fault_reason is None:
            self.fault_reason = link.fault_reason or self.heartbeat.check(link.clock())

    def zero(self) -> None:
        """Send the zero setpoint, then SYNC when the link produces it, so that a drive with a
        synchronous RPDO applies the zero now rather than at a SYNC that never comes."""
        self.write(0.0)
        if self.link.produces_sync and not self.link.send_sync():
            self.unsent_zero = True

    @property
    def warning(self) -> str | None:
        """The bus's error-passive or error-warning state, while it lasts."""
        return self.link.warning

    @property
    def zero_failed(self) -> bool:
        """The last write was a zero that could not be sent (its RPDO, or the SYNC after it)."""
        return self.unsent_zero

    def counters(self) -> dict[str, int]:
        return {"writes": self.writes, "setpoint": self.last_setpoint,
                "heartbeats": self.heartbeat.beats, **self.link.counters()}
