"""The rig emulator (``gpcd emulate``): the simulated plant behind the real drivers' interfaces.

The nonlinear plant of :mod:`sim.plant` runs on the emulator's own clock (monotonic in its own
process) behind the same kernel interfaces a real rig has:

- a pty streaming inclinometer frames (:data:`FRAME`, optionally with line noise and bad
  checksums), read by ``kind: serial``;
- a folder laid out like ``/sys/bus/counter`` whose ``count`` is a 16-bit wrapping count of the
  wheel, read by ``kind: counter``;
- a folder laid out like an IIO DAC whose ``out_voltage0_raw`` is read back as the torque
  command, written by ``kind: iio-dac``;
- or, instead of the counter and the DAC, a CANopen (CiA 301) drive on a python-can bus
  (:class:`CanDrive`) for ``kind: can``: across processes on python-can's ``udp_multicast``
  bus (``gpcd emulate --can``), in process on its ``virtual`` bus.

The body starts held at the initial tilt, as by a hand, and is let go when the command first
leaves zero (the controller engaged), or never with ``hold_deg``: a compliant hold (a hand
carrying the body's weight at that tilt, a spring and a damper) for ``gpcd jog``. Pushes are
external torque pulses on the body. The wiring itself can be wrong (``motor_sign``,
``encoder_sign``), so that commissioning can be tested.
"""

from __future__ import annotations

import copy
import math
import os
import random
import shutil
import tempfile
import time
import tty
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TextIO

import can
import yaml

from drivers import canopen
from drivers.base import Clock
from drivers.frames import BinaryFormat, encode_binary
from drivers.iio_dac import millivolts_for_raw
from gpcd.config import DEFAULT_CONFIG, Config, Disturbance
from gpcd.configreader import load_yaml
from gpcd.errors import RuntimeFailure
from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.loop import Loop, Waiter, sleep_then_spin
from sim.disturbances import schedule
from sim.plant import Plant

FRAME = BinaryFormat(header=b"\x55\x53", frame_length=8, offset=2, type="int16le", scale=0.01,
                     checksum="crc16-modbus")
"""The emulated inclinometer's frame: 55 53, int16le centidegrees, 2 spare bytes, CRC-16."""

COUNTS_PER_REV = 2000
"""A 500-line quadrature encoder, ×4 (a Maxon MR encoder on the EC-powermax 30)."""
COUNTER_CEILING = 65535
"""A 16-bit counter: the count wraps every 32.8 wheel revolutions."""
COUNTER_ORIGIN = COUNTER_CEILING - 50
"""The count at θ2 = 0: close below the ceiling, so the wrap comes within 9° of wheel travel."""
DAC_RANGE = (0, 4095)
DAC_SCALE_MV = 20000.0 / 4096
DAC_OFFSET = -2048
"""A 12-bit DAC spanning ±10 V: mV = (raw − 2048) × 4.8828125."""
STOP_DEG = 45.0
"""The mechanical stops of the body."""
TORQUE_CONSTANT_NM_PER_A = 0.05
"""The emulated CAN drive's motor: its int16 milliampere setpoint spans ±1.64 N m."""


@dataclass(frozen=True)
class EmulatorOptions:
    """How the emulated rig behaves; angles in degrees, rates in Hz, probabilities per frame."""

    initial_tilt_deg: float = 3.0
    disturbances: tuple[Disturbance, ...] = ()
    """Torques on the body, as ``sim.disturbances`` entries (``impulse``: a push)."""
    hold_deg: float | None = None
    hold_stiffness_nm_per_rad: float = 20.0
    line_noise: float = 0.0
    bad_checksums: float = 0.0
    frame_rate_hz: float = 500.0
    motor_sign: int = 1
    encoder_sign: int = 1
    seed: int = 0
    inertia_error: float = 0.0


class Body:
    """The plant, its hold, the torques of its disturbances (pushes), and the stops: everything
    but the interfaces. Of ``sim.disturbances`` the body takes the torques C1 (``impulse``,
    ``constant``), on the plant's time from the emulator's start."""

    def __init__(self, config: Config, options: EmulatorOptions) -> None:
        self.options = options
        self.plant = Plant(config.sim_plant, inertia_error=options.inertia_error,
                           torque_limit_nm=config.motor.torque_limit_nm,
                           max_step_s=config.sim.max_step_s, external_torque=self._external)
        tilt = options.initial_tilt_deg if options.hold_deg is None else options.hold_deg
        self.plant.set_state(theta1=math.radians(tilt))
        self.held = options.hold_deg is None  # a hand holds it until the controller engages
        self.hold_rad = math.radians(tilt)
        damping = 2.0 * math.sqrt(options.hold_stiffness_nm_per_rad * self.plant.inertia)
        self.spring = options.hold_stiffness_nm_per_rad if options.hold_deg is not None else 0.0
        self.damper = damping if options.hold_deg is not None else 0.0
        # The hand also carries the body's weight at the hold angle, so it rests there.
        self.hand_nm = -self.plant.ml * self.plant.g * math.sin(self.hold_rad) \
            if options.hold_deg is not None else 0.0
        self.stop_rad = math.radians(STOP_DEG)
        self.schedule = schedule(options.disturbances)

    def _external(self, t: float) -> float:
        p = self.plant
        c1 = self.hand_nm - self.spring * (p.theta1 - self.hold_rad) - self.damper * p.theta1_dot
        return c1 + self.schedule.torque_at(t)

    def release(self) -> None:
        self.held = False

    def on_stop(self) -> bool:
        """The body rests on a stop: there, still, and pressed against it by its net torque."""
        p = self.plant
        if abs(p.theta1) < self.stop_rad or p.theta1_dot * p.theta1 < 0.0:
            return False
        acc1, _ = p.accelerations(p.t, p.theta1)
        return acc1 * p.theta1 >= 0.0

    def advance(self, dt_s: float, torque_nm: float) -> None:
        """Hold ``torque_nm`` on the wheel for ``dt_s`` [s]."""
        p = self.plant
        p.set_torque(torque_nm)
        if self.held:
            p.t += dt_s  # the hand holds the body still; pushes keep their schedule
            return
        if self.on_stop():
            # The stop's reaction holds the body: θ̇1 = θ̈1 = 0, so eq (1)'s wheel row is
            # θ̈2 = C2/i2 alone (the free plant's −θ̈1 would spin the wheel up with no torque).
            acc2 = p.torque_nm / p.i2
            p.theta2 += dt_s * (p.theta2_dot + 0.5 * dt_s * acc2)
            p.theta2_dot += dt_s * acc2
            p.theta1, p.theta1_dot = math.copysign(self.stop_rad, p.theta1), 0.0
            p.t += dt_s
            return
        p.advance(dt_s)
        if abs(p.theta1) > self.stop_rad:
            # The impact is an impulse on the body alone: the wheel's absolute speed
            # θ̇1 + θ̇2 carries through it, so its speed relative to the body takes up θ̇1.
            p.theta1 = math.copysign(self.stop_rad, p.theta1)
            p.theta2_dot += p.theta1_dot
            p.theta1_dot = 0.0


class InclinometerPty:
    """The emulated inclinometer: a pty streaming :data:`FRAME` frames, optionally spoiled."""

    def __init__(self, options: EmulatorOptions) -> None:
        self.options = options
        self.rng = random.Random(options.seed)
        self.master = self.slave = -1
        self.port = ""
        self.frames = 0
        self.dropped = 0
        self.corrupted = 0
        self.noise_bytes = 0

    def open(self) -> None:
        self.master, self.slave = os.openpty()
        # Raw at once: bytes written before the driver opens the port must not be echoed
        # or translated by the line discipline. The slave stays open so the pty lives on.
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)

    def close(self) -> None:
        for name in ("master", "slave"):
            fd = getattr(self, name)
            if fd >= 0:
                os.close(fd)
                setattr(self, name, -1)

    def write_frame(self, theta1: float) -> None:
        frame = encode_binary(FRAME, math.degrees(theta1))
        opts = self.options
        if opts.bad_checksums and self.rng.random() < opts.bad_checksums:
            frame = frame[:-1] + bytes((frame[-1] ^ 0x5A,))
            self.corrupted += 1
        if opts.line_noise and self.rng.random() < opts.line_noise:
            noise = bytes(self.rng.randrange(256) for _ in range(self.rng.randint(1, 12)))
            self.noise_bytes += len(noise)
            frame = noise + frame
        try:
            os.write(self.master, frame)
            self.frames += 1
        except BlockingIOError:
            self.dropped += 1  # nobody is reading: the pty's buffer is full

    def driver_options(self) -> dict[str, Any]:
        """The ``kind: serial`` inclinometer that reads this pty."""
        return {"kind": "serial", "port": self.port, "baudrate": 115200, "format": "binary",
                "header": "55 53", "frame_length": FRAME.frame_length,
                "field": {"offset": FRAME.offset, "type": FRAME.type, "scale": FRAME.scale},
                "checksum": FRAME.checksum}


class SysfsRig:
    """The counter and DAC folders of one emulated rig, under ``folder``."""

    def __init__(self, folder: Path, options: EmulatorOptions) -> None:
        self.folder = folder
        self.options = options
        self.counter_path = folder / "counter0" / "count0" / "count"
        self.dac_path = folder / "iio:device0" / "out_voltage0_raw"
        self.count_fd = self.dac_fd = -1
        self.zero_raw = round(-DAC_OFFSET)
        self.last_raw = self.zero_raw

    def open(self) -> None:
        count_dir = self.counter_path.parent
        count_dir.mkdir(parents=True, exist_ok=True)
        for name, text in (("ceiling", str(COUNTER_CEILING)), ("floor", "0"),
                           ("count_mode", "normal"), ("count", str(COUNTER_ORIGIN))):
            (count_dir / name).write_text(text + "\n")
        dac_dir = self.dac_path.parent
        dac_dir.mkdir(parents=True, exist_ok=True)
        for name, text in (("name", "gpcd-emulated-dac"),
                           ("out_voltage0_scale", repr(DAC_SCALE_MV)),
                           ("out_voltage0_offset", str(DAC_OFFSET)),
                           ("out_voltage0_raw", str(self.zero_raw))):
            (dac_dir / name).write_text(text + "\n")
        self.count_fd = os.open(self.counter_path, os.O_WRONLY)
        self.dac_fd = os.open(self.dac_path, os.O_RDONLY)

    def close(self) -> None:
        for name in ("count_fd", "dac_fd"):
            fd = getattr(self, name)
            if fd >= 0:
                os.close(fd)
                setattr(self, name, -1)

    def dac_raw(self) -> int:
        """The raw code the motor driver last wrote (its first line: shorter writes leave the
        tail of longer ones behind in a regular file)."""
        text = os.pread(self.dac_fd, 32, 0)
        try:
            self.last_raw = int(text.split(b"\n", 1)[0])
        except ValueError:
            pass  # caught between a truncate and a write: keep the last code
        return self.last_raw

    def torque_nm(self, torque_per_volt: float) -> float:
        volts = millivolts_for_raw(self.dac_raw(), DAC_SCALE_MV, DAC_OFFSET) * 1e-3
        return volts * torque_per_volt * self.options.motor_sign

    def write_count(self, theta2: float) -> None:
        counts = round(self.options.encoder_sign * theta2 * COUNTS_PER_REV / (2.0 * math.pi))
        # Fixed width, so a shorter number never leaves digits of a longer one behind.
        count = (counts + COUNTER_ORIGIN) % (COUNTER_CEILING + 1)
        os.pwrite(self.count_fd, b"%-11d\n" % count, 0)

    def driver_options(self) -> dict[str, dict[str, Any]]:
        """The ``kind: counter`` encoder and ``kind: iio-dac`` motor on these folders."""
        return {"encoder": {"kind": "counter", "path": str(self.counter_path),
                            "counts_per_rev": COUNTS_PER_REV, "sign": 1},
                "motor": {"kind": "iio-dac", "path": str(self.dac_path),
                          "raw_range": list(DAC_RANGE)}}


BOOT_UP, STOPPED, PRE_OPERATIONAL = 0x00, 0x04, 0x7F
"""NMT states (CiA 301) besides :data:`drivers.canopen.OPERATIONAL`."""
NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x02, 0x80, 0x81, 0x82
MAX_SAMPLE_DELAY_S = 0.005
"""The longest scheduling delay of a SYNC that the emulated drive takes back."""
SYNCHRONOUS, EVENT_DRIVEN = 1, 255
"""PDO transmission types: 1 acts at every SYNC (a TPDO samples and sends, an RPDO applies
what it received since the last), 255 acts on the event (a TPDO on its event timer, an RPDO at
once)."""


class CanDrive:
    """A CANopen servo drive (CiA 301) in current mode, to the protocol rather than to gpcd.

    It boots into pre-operational, announcing itself with the boot-up message (0x700 + node,
    data 00), and produces its heartbeat (0x700 + node, the NMT state) every ``heartbeat_s``.
    NMT (COB-ID 0) start, stop, enter pre-operational, reset node / communication, addressed
    to its node id or to all (0), move it between states; PDOs flow in operational only.
    RPDO1 (0x200 + node): the current setpoint, int16 mA at byte 0, applied at once
    (``rpdo_type`` 255) or at the next SYNC (1). TPDO1 (0x180 + node): the position, int32
    counts at byte 0, sampled and sent at each SYNC (``tpdo_type`` 1) or every
    ``event_timer_s`` (255). Leaving operational drops the current to 0, as a CiA 402 drive's
    "disable operation" does. Messages of other nodes and its own echo are ignored.

    A drive samples at SYNC in hardware; this process reads the SYNC a scheduling delay later.
    With ``sample_at_arrival`` (real time, ``gpcd emulate``) the position is taken back to the
    SYNC's receive stamp (python-can's, wall-clock) along the wheel's speed, up to
    :data:`MAX_SAMPLE_DELAY_S`.
    """

    def __init__(self, bus: can.BusABC, node_id: int, options: EmulatorOptions, *,
                 torque_constant_nm_per_a: float = TORQUE_CONSTANT_NM_PER_A,
                 tpdo_type: int = SYNCHRONOUS, rpdo_type: int = SYNCHRONOUS,
                 heartbeat_s: float = 0.1, event_timer_s: float = 0.001,
                 sample_at_arrival: bool = False,
                 bus_options: Mapping[str, Any] | None = None) -> None:
        self.bus = bus
        self.node_id = node_id
        self.nm_per_ma = torque_constant_nm_per_a * 1e-3
        self.torque_constant_nm_per_a = torque_constant_nm_per_a
        self.options = options
        self.tpdo_type = tpdo_type
        self.rpdo_type = rpdo_type
        self.heartbeat_ns = round(heartbeat_s * 1e9)
        self.event_timer_ns = round(event_timer_s * 1e9)
        self.sample_at_arrival = sample_at_arrival
        self.bus_options = dict(bus_options or {})
        """``interface``, ``channel`` (and ``port``) of the bus, for the emitted config."""
        self.state = BOOT_UP
        self.next_heartbeat_ns = self.next_tpdo_ns = 0
        self.setpoint_ma = 0
        """The setpoint the drive applies [mA]."""
        self.received_ma: int | None = None
        """A synchronous RPDO's setpoint waiting for the next SYNC."""
        self.beating = True
        self.inbox: deque[can.Message] = deque()
        self.syncs = self.tpdos = 0

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def boot(self, now_ns: int) -> None:
        """Power on: the boot-up message, then pre-operational."""
        self.setpoint_ma = 0
        self.received_ma = None
        self._send(canopen.HEARTBEAT + self.node_id, canopen.encode_heartbeat(BOOT_UP))
        self.state = PRE_OPERATIONAL
        self.next_heartbeat_ns = now_ns + self.heartbeat_ns

    def torque_nm(self) -> float:
        """The torque the drive applies to the wheel [N m]."""
        return self.setpoint_ma * self.nm_per_ma * self.options.motor_sign

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for a message (kept for :meth:`serve`); whether one came."""
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return False
        self.inbox.append(msg)
        return True

    def serve(self, now_ns: int, theta2: float, theta2_dot: float = 0.0) -> None:
        """Handle what arrived, the wheel at ``theta2`` [rad] and ``theta2_dot`` [rad/s] now;
        then the timers."""
        if self.state == BOOT_UP:
            self.boot(now_ns)
        inbox = self.inbox
        while (msg := inbox.popleft() if inbox else self.bus.recv(0.0)) is not None:
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            cob_id = msg.arbitration_id
            if cob_id == canopen.NMT:
                self._nmt(msg.data, now_ns)
            elif self.state != canopen.OPERATIONAL:
                continue
            elif cob_id == canopen.SYNC:
                self.syncs += 1
                if self.received_ma is not None:
                    self.setpoint_ma, self.received_ma = self.received_ma, None
                if self.tpdo_type == SYNCHRONOUS:
                    late_s = 0.0
                    if self.sample_at_arrival and msg.timestamp:
                        late_s = min(max(time.time() - msg.timestamp, 0.0), MAX_SAMPLE_DELAY_S)
                    self._send_position(theta2 - theta2_dot * late_s)
            elif cob_id == canopen.RPDO1 + self.node_id:
                value = canopen.decode_int(msg.data, "int16")
                if value is None:
                    continue
                if self.rpdo_type == SYNCHRONOUS:
                    self.received_ma = value
                else:
                    self.setpoint_ma = value
        if (self.state == canopen.OPERATIONAL and self.tpdo_type == EVENT_DRIVEN
                and now_ns >= self.next_tpdo_ns):
            self.next_tpdo_ns = max(self.next_tpdo_ns + self.event_timer_ns, now_ns)
            self._send_position(theta2)
        if self.beating and now_ns >= self.next_heartbeat_ns:
            self.next_heartbeat_ns = now_ns + self.heartbeat_ns
            self._send(canopen.HEARTBEAT + self.node_id, canopen.encode_heartbeat(self.state))

    def _nmt(self, data: bytes | bytearray, now_ns: int) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        if command == canopen.NMT_START:
            self.state = canopen.OPERATIONAL
        elif command in (NMT_STOP, NMT_PRE_OPERATIONAL):
            self.state = STOPPED if command == NMT_STOP else PRE_OPERATIONAL
            self.setpoint_ma = 0
            self.received_ma = None
        elif command in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
            self.boot(now_ns)

    def _send_position(self, theta2: float) -> None:
        counts = round(self.options.encoder_sign * theta2 * COUNTS_PER_REV / (2.0 * math.pi))
        counts = (counts + 2**31) % 2**32 - 2**31
        self._send(canopen.TPDO1 + self.node_id, canopen.encode_int(counts, "int32"))
        self.tpdos += 1

    def driver_options(self) -> dict[str, dict[str, Any]]:
        """The ``kind: can`` encoder and motor that talk to this drive."""
        sync = SYNCHRONOUS in (self.tpdo_type, self.rpdo_type)  # someone must produce SYNC
        link = {"kind": "can", **self.bus_options, "node_id": self.node_id}
        return {"encoder": {**link, "counts_per_rev": COUNTS_PER_REV, "sign": 1, "sync": sync,
                            "nmt_start": True},
                "motor": {**link, "mode": "current",
                          "torque_constant_nm_per_a": self.torque_constant_nm_per_a}}


def source_mapping(path: str | Path | None) -> dict[str, Any]:
    """The YAML mapping of the config at ``path`` (the packaged default when None), as written:
    :meth:`Emulator.rig_config` keeps every section but ``drivers``. Load it with
    :func:`gpcd.config.load` first, which names what is wrong with it."""
    if path is None:
        text = resources.files("gpcd.configs").joinpath(DEFAULT_CONFIG).read_text("utf-8")
    else:
        text = Path(path).read_text("utf-8")
    data = load_yaml(text)
    return data if isinstance(data, dict) else {}


@dataclass
class Emulator:
    """The plant, its inclinometer pty and a :class:`SysfsRig` (or a :class:`CanDrive`),
    advanced by :meth:`tick`."""

    config: Config
    folder: Path
    options: EmulatorOptions = EmulatorOptions()
    clock: Clock = time.monotonic_ns
    can_drive: CanDrive | None = None
    truth: TextIO | None = None

    def __post_init__(self) -> None:
        self.body = Body(self.config, self.options)
        self.pty = InclinometerPty(self.options)
        self.rig = SysfsRig(self.folder, self.options) if self.can_drive is None else None
        self.torque_per_volt = self.config.motor.torque_per_volt
        self.start_ns = self.last_ns = self.next_frame_ns = self.next_truth_ns = 0
        self.frame_ns = round(1e9 / self.options.frame_rate_hz)
        self.created_folder = False

    def open(self) -> None:
        if self.rig is not None:
            self.created_folder = not self.folder.exists()
            self.rig.open()
        self.pty.open()
        self.start_ns = self.last_ns = self.next_frame_ns = self.next_truth_ns = self.clock()
        if self.can_drive is not None:
            self.can_drive.boot(self.start_ns)
        if self.truth is not None:
            self.truth.write("t,theta1,theta1_dot,theta2,theta2_dot,torque_nm,held\n")

    def close(self) -> None:
        self.pty.close()
        if self.rig is not None:
            self.rig.close()
            if self.created_folder:
                shutil.rmtree(self.folder, ignore_errors=True)
        if self.truth is not None:
            self.truth.flush()

    def tick(self) -> None:
        """Advance the plant to now under the torque applied so far, then read the command and
        publish the sensors."""
        now = self.clock()
        body, rig, drive = self.body, self.rig, self.can_drive
        torque = rig.torque_nm(self.torque_per_volt) if rig is not None else \
            drive.torque_nm() if drive is not None else 0.0
        body.advance((now - self.last_ns) * 1e-9, torque)
        self.last_ns = now
        plant = body.plant
        if rig is not None:
            if body.held and rig.last_raw != rig.zero_raw:
                body.release()
            rig.write_count(plant.theta2)
        elif drive is not None:
            drive.serve(now, plant.theta2, plant.theta2_dot)  # a SYNC's answer: the wheel now
            if body.held and drive.setpoint_ma != 0:
                body.release()
        if now >= self.next_frame_ns:
            self.next_frame_ns += self.frame_ns
            if self.next_frame_ns < now:
                self.next_frame_ns = now + self.frame_ns
            self.pty.write_frame(plant.theta1)
        if self.truth is not None and now >= self.next_truth_ns:
            self.next_truth_ns = now + 10_000_000
            self.truth.write(f"{(now - self.start_ns) * 1e-9:.6f},{plant.theta1:.6g},"
                             f"{plant.theta1_dot:.6g},{plant.theta2:.6g},"
                             f"{plant.theta2_dot:.6g},{plant.torque_nm:.6g},{int(body.held)}\n")

    def run(self, stop: Callable[[], bool], tick_s: float = 0.001,
            wait: Waiter | None = None) -> None:
        """Tick every ``tick_s`` [s] on a :class:`gpcd.runtime.loop.Loop` of the emulator's
        clock until ``stop()``. ``wait`` is the loop's wait (a :class:`VirtualClock`'s
        ``sleep_until`` runs the emulator in lockstep); by default it sleeps, and with a CAN
        drive it also ticks at once whenever a message arrives (a SYNC is answered when it
        comes)."""
        Loop(round(tick_s * 1e9), self.clock, wait or self._wait()).run(_Ticking(self, stop))

    def lockstep(self, tick_s: float = 0.001, then: Callable[[], None] | None = None) -> Waiter:
        """The wait of a loop that shares the emulator's :class:`VirtualClock` in its process
        (a controller, ``gpcd jog``): the clock advances a tick at a time to the deadline, the
        emulator ticking at each, then ``then`` runs (the tests let the pty hand over its
        frames there)."""
        clock = self.clock
        if not isinstance(clock, VirtualClock):
            raise TypeError("lockstep needs the emulator on a VirtualClock")
        tick_ns = round(tick_s * 1e9)

        def wait(deadline_ns: int) -> None:
            while clock() < deadline_ns:
                clock.advance(tick_ns)
                self.tick()
            if then is not None:
                then()

        return wait

    def _wait(self) -> Waiter:
        """Sleep to the deadline (no spin: a late tick only holds the torque longer); with a
        CAN drive, receive until it, ticking at each message."""
        clock, drive = self.clock, self.can_drive
        if drive is None:
            return sleep_then_spin(clock, spin_ns=0)

        def receive(deadline_ns: int) -> None:
            while (remaining := deadline_ns - clock()) > 0:
                if drive.wait(remaining * 1e-9):
                    self.tick()

        return receive

    def driver_options(self) -> dict[str, Any]:
        """The ``drivers`` section for the real drivers on this rig."""
        pty = self.pty.driver_options()
        rest = self.rig.driver_options() if self.rig is not None else \
            self.can_drive.driver_options() if self.can_drive is not None else {}
        return {"inclinometer": pty, **rest}

    def rig_config(self, source: Mapping[str, Any] | None = None, arming: str = "auto") -> str:
        """A config YAML for ``gpcd start``: ``source`` (the mapping the emulator's config was
        read from; the defaults when None) with its ``drivers`` pointed at this rig and
        ``safety.arming`` set, every other key as it was."""
        data: dict[str, Any] = copy.deepcopy(dict(source or {}))
        safety = data.get("safety")
        data["safety"] = {**(safety if isinstance(safety, dict) else {}), "arming": arming}
        data["drivers"] = self.driver_options()
        return ("# Written by `gpcd emulate`: the real drivers on an emulated rig "
                "(sim/emulator.py).\n"
                "# safety.arming is auto only because nobody stands beside an emulated "
                "pendulum;\n# a real rig keeps the default, manual: `gpcd arm` once a person "
                "holds it upright.\n"
                + yaml.safe_dump(data, sort_keys=False, default_flow_style=False))


class _Ticking:
    """The emulator as a :class:`gpcd.runtime.loop.Service`: a tick per cycle, until ``stop()``."""

    def __init__(self, emulator: Emulator, stop: Callable[[], bool]) -> None:
        self.emulator = emulator
        self.stop = stop

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        self.emulator.tick()

    def slack(self, next_deadline_ns: int) -> bool:
        return not self.stop()


class RigError(RuntimeFailure):
    """The emulated rig cannot be laid out: its bus, its folders or its truth file."""


CAN_GROUP = "239.74.163.2"
"""python-can's default IPv4 group for ``udp_multicast`` (UdpMulticastBus.DEFAULT_GROUP_IPv4)."""
CAN_PORT = 43113
"""python-can's default ``udp_multicast`` port."""


def udp_multicast_drive(options: EmulatorOptions, node_id: int, channel: str = CAN_GROUP,
                        port: int = CAN_PORT, *, tpdo_type: int = SYNCHRONOUS,
                        rpdo_type: int = SYNCHRONOUS) -> CanDrive:
    """A :class:`CanDrive` on python-can's ``udp_multicast`` bus, for the drivers of another
    process (samples taken back to the SYNC's arrival); :class:`RigError` if the bus will not
    open."""
    try:
        bus = can.Bus(interface="udp_multicast", channel=channel, port=port)
    except (can.CanError, OSError, ValueError) as exc:
        hint = " (pip install 'gpcd[can]')" if "msgpack" in str(exc) else ""
        raise RigError(f"cannot open the udp_multicast bus {channel}:{port}: {exc}{hint}"
                       ) from None
    return CanDrive(bus, node_id, options, tpdo_type=tpdo_type, rpdo_type=rpdo_type,
                    sample_at_arrival=True,
                    bus_options={"interface": "udp_multicast", "channel": channel, "port": port})


@contextmanager
def open_rig(config: Config, options: EmulatorOptions, *, folder: Path | None = None,
                 can_drive: CanDrive | None = None, truth: Path | None = None
                 ) -> Iterator[Emulator]:
    """An opened :class:`Emulator` on the monotonic clock (``gpcd emulate``), and on the way
    out everything it holds closed: the emulator, the drive's bus, the ``truth`` CSV (written
    line-buffered, so a reader sees the plant within a row), and a temporary folder made when
    ``folder`` is None. :class:`RigError` when the rig cannot be laid out."""
    with ExitStack() as stack:
        if can_drive is not None:
            stack.callback(can_drive.bus.shutdown)
        if folder is None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(
                prefix="gpcd-emulate-"))) / "rig"
        try:
            out = stack.enter_context(open(truth, "w", encoding="utf-8", buffering=1)) \
                if truth is not None else None
            emulator = Emulator(config, folder, options, truth=out, can_drive=can_drive)
            emulator.open()
        except OSError as exc:
            raise RigError(f"cannot lay out the rig: {exc}") from None
        stack.callback(emulator.close)
        yield emulator
