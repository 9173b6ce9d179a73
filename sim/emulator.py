"""The rig emulator (``gpcd emulate``): the simulated plant behind the real drivers' interfaces.

The nonlinear plant of :mod:`sim.plant` runs on the emulator's own clock (monotonic in its own
process) behind the same kernel interfaces a real rig has:

- a pty streaming inclinometer frames (:data:`FRAME`, optionally with line noise and bad
  checksums), read by ``kind: serial``;
- a folder laid out like ``/sys/bus/counter`` whose ``count`` is a 16-bit wrapping count of the
  wheel, read by ``kind: counter``;
- a folder laid out like an IIO DAC whose ``out_voltage0_raw`` is read back as the torque
  command, written by ``kind: iio-dac``;
- or, in process, a CANopen drive on a python-can bus (:class:`CanDrive`) for ``kind: can``.

The body starts held at the initial tilt, as by a hand, and is let go when the command first
leaves zero (the controller engaged), or never with ``hold_deg``: a compliant hold (a hand
carrying the body's weight at that tilt, a spring and a damper) for ``gpcd jog``. Pushes are
external torque pulses on the body. The wiring itself can be wrong (``motor_sign``,
``encoder_sign``), so that commissioning can be tested.
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import can

from drivers import canopen
from drivers.base import Clock
from drivers.frames import BinaryFormat, encode_binary
from drivers.iio_dac import millivolts_for_raw
from gpcd.config import Config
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


@dataclass(frozen=True)
class Push:
    """A torque pulse on the body: ``torque_nm`` [N m] from ``at_s`` for ``duration_s`` [s]."""

    at_s: float
    torque_nm: float
    duration_s: float = 0.1

    @classmethod
    def parse(cls, text: str) -> Push:
        """``"T:NM"`` or ``"T:NM:DURATION"``; raises ValueError."""
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ValueError(f"a push is AT_S:TORQUE_NM[:DURATION_S], not {text!r}")
        values = [float(p) for p in parts]
        if not all(math.isfinite(v) for v in values) or values[0] < 0 or (
                len(values) == 3 and values[2] <= 0):
            raise ValueError(f"a push needs a time >= 0 and a duration > 0, not {text!r}")
        return cls(*values)


@dataclass(frozen=True)
class EmulatorOptions:
    """How the emulated rig behaves; angles in degrees, rates in Hz, probabilities per frame."""

    initial_tilt_deg: float = 3.0
    pushes: tuple[Push, ...] = ()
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
    """The plant, its hold, the pushes, and the stops: everything but the interfaces."""

    def __init__(self, config: Config, options: EmulatorOptions) -> None:
        self.options = options
        self.plant = Plant(config.plant, inertia_error=options.inertia_error,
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

    def _external(self, t: float) -> float:
        p = self.plant
        c1 = self.hand_nm - self.spring * (p.theta1 - self.hold_rad) - self.damper * p.theta1_dot
        for push in self.options.pushes:
            if push.at_s <= t < push.at_s + push.duration_s:
                c1 += push.torque_nm
        return c1

    def release(self) -> None:
        self.held = False

    def advance(self, dt_s: float, torque_nm: float) -> None:
        """Hold ``torque_nm`` on the wheel for ``dt_s`` [s]."""
        p = self.plant
        p.set_torque(torque_nm)
        if self.held:
            p.t += dt_s  # the hand holds the body still; pushes keep their schedule
            return
        p.advance(dt_s)
        if abs(p.theta1) > self.stop_rad:
            p.theta1 = math.copysign(self.stop_rad, p.theta1)
            p.theta1_dot = 0.0


class SysfsRig:
    """The pty, counter and DAC of one emulated rig, under ``folder``."""

    def __init__(self, folder: Path, options: EmulatorOptions) -> None:
        self.folder = folder
        self.options = options
        self.rng = random.Random(options.seed)
        self.counter_path = folder / "counter0" / "count0" / "count"
        self.dac_path = folder / "iio:device0" / "out_voltage0_raw"
        self.master = self.slave = self.count_fd = self.dac_fd = -1
        self.port = ""
        self.frames = 0
        self.dropped = 0
        self.corrupted = 0
        self.noise_bytes = 0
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
        self.master, self.slave = os.openpty()
        # Raw at once: bytes written before the driver opens the port must not be echoed
        # or translated by the line discipline. The slave stays open so the pty lives on.
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)

    def close(self) -> None:
        for name in ("master", "slave", "count_fd", "dac_fd"):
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


class CanDrive:
    """A CANopen drive on a python-can bus: current setpoints in (RPDO1, int16 mA), the wheel
    position out (TPDO1, int32 counts) and a heartbeat every ``heartbeat_s``."""

    def __init__(self, bus: can.BusABC, node_id: int, torque_constant_nm_per_a: float,
                 options: EmulatorOptions, heartbeat_s: float = 0.1) -> None:
        self.bus = bus
        self.node_id = node_id
        self.nm_per_ma = torque_constant_nm_per_a * 1e-3
        self.options = options
        self.heartbeat_ns = round(heartbeat_s * 1e9)
        self.next_heartbeat_ns = 0
        self.setpoint_ma = 0
        self.beating = True

    def torque_nm(self, now_ns: int) -> float:
        while (msg := self.bus.recv(0.0)) is not None:
            if msg.arbitration_id == canopen.RPDO1 + self.node_id:
                value = canopen.decode_int(msg.data, "int16")
                if value is not None:
                    self.setpoint_ma = value
        return self.setpoint_ma * self.nm_per_ma * self.options.motor_sign

    def publish(self, theta2: float, now_ns: int) -> None:
        counts = round(self.options.encoder_sign * theta2 * COUNTS_PER_REV / (2.0 * math.pi))
        counts = (counts + 2**31) % 2**32 - 2**31
        self.bus.send(can.Message(arbitration_id=canopen.TPDO1 + self.node_id,
                                  data=canopen.encode_int(counts, "int32"), is_extended_id=False))
        if self.beating and now_ns >= self.next_heartbeat_ns:
            self.next_heartbeat_ns = now_ns + self.heartbeat_ns
            self.bus.send(can.Message(arbitration_id=canopen.HEARTBEAT + self.node_id,
                                      data=canopen.encode_heartbeat(canopen.OPERATIONAL),
                                      is_extended_id=False))


@dataclass
class Emulator:
    """The plant and a :class:`SysfsRig` (or a :class:`CanDrive`), advanced by :meth:`tick`."""

    config: Config
    folder: Path
    options: EmulatorOptions = EmulatorOptions()
    clock: Clock = time.monotonic_ns
    can_drive: CanDrive | None = None
    truth: TextIO | None = None

    def __post_init__(self) -> None:
        self.body = Body(self.config, self.options)
        self.rig = SysfsRig(self.folder, self.options) if self.can_drive is None else None
        self.torque_per_volt = self.config.motor.torque_per_volt
        self.start_ns = self.last_ns = self.next_frame_ns = self.next_truth_ns = 0
        self.frame_ns = round(1e9 / self.options.frame_rate_hz)
        self.created_folder = False

    def open(self) -> None:
        if self.rig is not None:
            self.created_folder = not self.folder.exists()
            self.rig.open()
        self.start_ns = self.last_ns = self.next_frame_ns = self.next_truth_ns = self.clock()
        if self.truth is not None:
            self.truth.write("t,theta1,theta1_dot,theta2,theta2_dot,torque_nm,held\n")

    def close(self) -> None:
        if self.rig is not None:
            self.rig.close()
            if self.created_folder:
                shutil.rmtree(self.folder, ignore_errors=True)
        if self.truth is not None:
            self.truth.flush()

    def tick(self) -> None:
        """Read the command, advance the plant to now under it, publish the sensors."""
        now = self.clock()
        body = self.body
        if self.rig is not None:
            torque = self.rig.torque_nm(self.torque_per_volt)
            if body.held and self.rig.last_raw != self.rig.zero_raw:
                body.release()
        else:
            assert self.can_drive is not None
            torque = self.can_drive.torque_nm(now)
            if body.held and self.can_drive.setpoint_ma != 0:
                body.release()
        body.advance((now - self.last_ns) * 1e-9, torque)
        self.last_ns = now
        plant = body.plant
        if self.rig is not None:
            self.rig.write_count(plant.theta2)
            if now >= self.next_frame_ns:
                self.next_frame_ns += self.frame_ns
                if self.next_frame_ns < now:
                    self.next_frame_ns = now + self.frame_ns
                self.rig.write_frame(plant.theta1)
        else:
            assert self.can_drive is not None
            self.can_drive.publish(plant.theta2, now)
        if self.truth is not None and now >= self.next_truth_ns:
            self.next_truth_ns = now + 10_000_000
            self.truth.write(f"{(now - self.start_ns) * 1e-9:.6f},{plant.theta1:.6g},"
                             f"{plant.theta1_dot:.6g},{plant.theta2:.6g},"
                             f"{plant.theta2_dot:.6g},{plant.torque_nm:.6g},{int(body.held)}\n")

    def run(self, stop: Callable[[], bool], tick_s: float = 0.001,
            sleep: Callable[[float], None] | None = None) -> None:
        """Tick every ``tick_s`` [s] on absolute deadlines until ``stop()``."""
        sleep = sleep or time.sleep
        tick_ns = round(tick_s * 1e9)
        deadline = self.clock()
        while not stop():
            self.tick()
            deadline += tick_ns
            wait = deadline - self.clock()
            if wait > 0:
                sleep(wait * 1e-9)
            else:
                deadline = self.clock()

    def rig_config(self, arming: str = "auto") -> str:
        """A config YAML for ``gpcd start`` pointing the real drivers at this rig."""
        assert self.rig is not None
        c = self.config
        p, ctl, m, s = c.plant, c.controller, c.motor, c.safety
        return f"""\
# Written by `gpcd emulate`: the real drivers on an emulated rig (sim/emulator.py).
plant:              # the emulated plant's parameters, which the controller is designed on
  m1: {p.m1!r}
  m2: {p.m2!r}
  l1: {p.l1!r}
  l2: {p.l2!r}
  i1: {p.i1!r}
  i2: {p.i2!r}
  g: {p.g!r}
controller:
  period_s: {ctl.period_s!r}
  horizon: {ctl.horizon}
  lambda: {ctl.lambda_!r}
  terminal_weight: {list(ctl.terminal_weight)!r}
motor:
  torque_per_volt: {m.torque_per_volt!r}
  voltage_limit: {m.voltage_limit!r}
  sign: {m.sign}
safety:
  # auto only because nobody stands beside an emulated pendulum; a real rig keeps the
  # default, manual: `gpcd arm` once a person holds it upright.
  arming: {arming}
  engage_tilt_deg: {s.engage_tilt_deg!r}
  max_tilt_deg: {s.max_tilt_deg!r}
  max_wheel_speed_rad_s: {s.max_wheel_speed_rad_s!r}
  sensor_timeout_s: {s.sensor_timeout_s!r}
  max_overruns: {s.max_overruns}
drivers:
  inclinometer:
    kind: serial
    port: {json.dumps(self.rig.port)}
    baudrate: 115200
    format: binary
    header: "55 53"
    frame_length: {FRAME.frame_length}
    field: {{offset: {FRAME.offset}, type: {FRAME.type}, scale: {FRAME.scale!r}}}
    checksum: {FRAME.checksum}
  encoder:
    kind: counter
    path: {json.dumps(str(self.rig.counter_path))}
    counts_per_rev: {COUNTS_PER_REV}
    sign: 1
  motor:
    kind: iio-dac
    path: {json.dumps(str(self.rig.dac_path))}
    raw_range: [{DAC_RANGE[0]}, {DAC_RANGE[1]}]
"""
