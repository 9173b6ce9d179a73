"""The rig emulator behind the real drivers, in process and in lockstep on a virtual clock.

The same controller step as the daemon (``gpcd.runtime.cycle``) runs on drivers built from the
config the emulator emits: serial on its pty, counter and IIO DAC on its folders; and, on
python-can's virtual bus, the CAN encoder and motor against an emulated CANopen drive."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import signal
import struct
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen as canopen_stack  # the PyPI package; drivers.canopen is gpcd's codecs
import pytest
import yaml
from drivertools import GPCD, close_rig, emulated_rig, wait_for_frames

from drivers import canopen
from drivers.base import DriverContext, Inclinometer, Sample
from drivers.registry import Drivers, build
from gpcd.config import Config, Disturbance, load, parse
from gpcd.controller import make_step
from gpcd.gain import gain_for
from gpcd.runtime import loop as runtime_loop
from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.cycle import Cycle
from gpcd.runtime.telemetry import TelemetryRing
from gpcd.safety import FAULT, RUNNING, Supervisor
from gpcd.tools.runs import read_run
from sim.disturbances import parse_push
from sim.emulator import (
    COUNTER_CEILING,
    COUNTS_PER_REV,
    EVENT_DRIVEN,
    STOP_DEG,
    Body,
    CanDrive,
    Emulator,
    EmulatorOptions,
    source_mapping,
)

ROOT = Path(__file__).resolve().parent.parent

PERIOD_NS = 10_000_000
TICK_NS = 1_000_000
PUSH_AT_1_5_S = Disturbance("impulse", start_s=1.5, duration_s=0.1, torque_nm=0.5)
"""A push (``sim.disturbances`` impulse) of 0.5 N m for 0.1 s at 1.5 s."""


@dataclass
class Run:
    tilt_deg: list[float] = field(default_factory=list)
    raw_counts: list[int] = field(default_factory=list)


class Loop:
    """The controller step on ``drivers``, the emulator ticking at 1 kHz between cycles."""

    def __init__(self, config: Config, emulator: Emulator, drivers: Drivers,
                 clock: VirtualClock) -> None:
        self.emulator = emulator
        self.drivers = drivers
        self.clock = clock
        self.supervisor = Supervisor(armed=True)
        self.step = make_step(config, gain_for(config), self.supervisor)
        self.cycle = Cycle(drivers, self.step, config.motor.torque_per_volt,
                           TelemetryRing(16, with_truth=False))
        self.step.reset(clock())

    def run(self, seconds: float, run: Run | None = None) -> None:
        """``seconds`` of control cycles on :class:`gpcd.runtime.loop.Loop`, in lockstep: the
        loop's wait ticks the emulator every TICK_NS up to each deadline."""
        wait = self.emulator.lockstep(TICK_NS * 1e-9, then=lambda: wait_for_frames(self.drivers))
        runtime_loop.Loop(PERIOD_NS, self.clock, wait).run(
            _Controlled(self, round(seconds * 1e9 / PERIOD_NS), run))


@dataclass
class _Controlled:
    """``cycles`` control cycles of ``loop``, recording the body's tilt and the raw count."""

    loop: Loop
    cycles: int
    record: Run | None

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        loop, run = self.loop, self.record
        loop.cycle.control(wake_ns)
        if run is not None:
            run.tilt_deg.append(math.degrees(loop.emulator.body.plant.theta1))
            if loop.emulator.rig is not None:
                run.raw_counts.append(int(loop.emulator.rig.counter_path.read_text()))

    def slack(self, next_deadline_ns: int) -> bool:
        self.cycles -= 1
        return self.cycles > 0


def sysfs_loop(tmp_path: Path, options: EmulatorOptions) -> tuple[Loop, Config]:
    clock = VirtualClock(10**9)
    emulator, config, drivers = emulated_rig(tmp_path / "rig", options, clock)
    return Loop(config, emulator, drivers, clock), config


def close(loop: Loop) -> None:
    close_rig(loop.emulator, loop.drivers)


def test_emitted_config_names_the_real_drivers(tmp_path: Path) -> None:
    loop, config = sysfs_loop(tmp_path, EmulatorOptions())
    try:
        assert [config.drivers.spec(r).kind for r in ("inclinometer", "encoder", "motor")] == \
            ["serial", "counter", "iio-dac"]
        assert config.safety.arming == "auto"
        assert "arming: auto" in loop.emulator.rig_config()
        assert config.drivers.inclinometer.options["port"] == loop.emulator.pty.port
    finally:
        close(loop)


SOURCE = """
controller: {kind: lqr, lambda: 40, terminal_weight: [1, 1, 1], period_s: 0.005}
estimator: {kind: filtered, cutoff_hz: 12.5}
motor: {torque_per_volt: 0.0828, voltage_limit: 10.0}
safety: {max_tilt_deg: 30, sensor_timeout_s: 0.1}
sim: {initial_tilt_deg: 2, sensors: realistic}
drivers: {inclinometer: {kind: sim}, encoder: {kind: sim}, motor: {kind: sim}}
"""


@pytest.mark.parametrize("name", ["lqr.yaml", "source.yaml"])
def test_emitted_config_is_the_source_with_only_its_drivers_replaced(tmp_path: Path,
                                                                    name: str) -> None:
    """Issue 8 item 17: controller.kind, the estimator and every other key survive."""
    path = ROOT / "config" / name
    if name == "source.yaml":
        path = tmp_path / name
        path.write_text(SOURCE)
    config, source = load(path), source_mapping(path)
    emulator = Emulator(config, tmp_path / "rig", EmulatorOptions())
    emulator.open()
    try:
        text = emulator.rig_config(source)
    finally:
        emulator.close()
    emitted = parse(text, "<emitted>")
    for section in ("plant", "controller", "estimator", "motor", "sim", "runtime"):
        assert getattr(emitted, section) == getattr(config, section), section
    assert emitted.safety == dataclasses.replace(config.safety, arming="auto")
    assert [emitted.drivers.spec(r).kind for r in ("inclinometer", "encoder", "motor")] == \
        ["serial", "counter", "iio-dac"]
    data = yaml.safe_load(text)
    assert {k: v for k, v in data.items() if k not in ("drivers", "safety")} == \
        {k: v for k, v in source.items() if k not in ("drivers", "safety")}
    if name == "lqr.yaml":
        assert emitted.controller.kind == "lqr"
    else:
        assert emitted.estimator.kind == "filtered" and emitted.estimator.cutoff_hz == 12.5
        assert emitted.controller.period_s == 0.005 and emitted.safety.max_tilt_deg == 30


def test_the_body_resting_on_its_stop_spins_the_wheel_only_by_its_torque() -> None:
    """Issue 8 item 17: on the stop θ̇1 = θ̈1 = 0, so θ̈2 = C2/i2 (no ramp at zero torque)."""
    config = Config()
    body = Body(config, EmulatorOptions(initial_tilt_deg=20.0))
    body.release()
    p = body.plant
    for _ in range(1000):  # it falls onto its stop
        body.advance(0.001, 0.0)
    assert p.theta1 == pytest.approx(math.radians(STOP_DEG)) and p.theta1_dot == 0.0
    w2, th2 = p.theta2_dot, p.theta2
    for _ in range(1000):
        body.advance(0.001, 0.0)
    assert p.theta2_dot == pytest.approx(w2, abs=1e-9)  # was a ramp of ~47 rad/s^2
    assert p.theta2 == pytest.approx(th2 + w2 * 1.0, abs=1e-6)
    c2 = -0.01  # presses it harder onto the stop
    for _ in range(500):
        body.advance(0.001, c2)
    assert p.theta1 == math.radians(STOP_DEG)
    assert p.theta2_dot == pytest.approx(w2 + c2 / config.plant.i2 * 0.5, rel=1e-9)
    for _ in range(50):
        body.advance(0.001, 2.5)  # more than gravity's 2.39 N m: it lifts off the stop
    assert p.theta1 < math.radians(STOP_DEG) and p.theta1_dot < 0.0


def test_holds_through_a_push_with_line_noise_and_a_wrapping_counter(tmp_path: Path) -> None:
    options = EmulatorOptions(initial_tilt_deg=3.0, disturbances=(PUSH_AT_1_5_S,),
                              line_noise=0.05, bad_checksums=0.05, seed=7)
    loop, _ = sysfs_loop(tmp_path, options)
    try:
        run = Run()
        loop.run(5.0, run)
        pty = loop.emulator.pty
        assert loop.supervisor.state == RUNNING, loop.supervisor.fault_reason
        assert not loop.emulator.body.held
        assert max(abs(t) for t in run.tilt_deg[160:]) > 1.0  # the push did move it
        assert max(abs(t) for t in run.tilt_deg[-100:]) < 0.5  # and it came back
        # Every rejected byte is one the emulator spoiled: the noise and the corrupted frames.
        spoiled = pty.noise_bytes + pty.corrupted * 8
        assert pty.corrupted > 5 and pty.noise_bytes > 50
        assert abs(loop.drivers.inclinometer.bad_bytes - spoiled) <= 20
        # The 16-bit count wrapped, and the driver's wheel angle followed the true one.
        assert max(run.raw_counts) > COUNTER_CEILING - 100 and min(run.raw_counts) < 1000
        plant = loop.emulator.body.plant
        wheel = loop.drivers.encoder.poll()
        assert wheel is not None
        assert abs(plant.theta2) > 2 * math.pi * 51 / COUNTS_PER_REV
        assert wheel.value - (COUNTER_CEILING - 50) * 2 * math.pi / COUNTS_PER_REV == \
            pytest.approx(plant.theta2, abs=2 * 2 * math.pi / COUNTS_PER_REV)
    finally:
        close(loop)


def test_zero_leaves_the_dac_at_zero_volts_and_a_vanished_rig_is_a_fault(
        tmp_path: Path) -> None:
    loop, _ = sysfs_loop(tmp_path, EmulatorOptions(initial_tilt_deg=2.0))
    try:
        loop.run(0.5)
        rig = loop.emulator.rig
        assert rig is not None
        assert rig.last_raw != rig.zero_raw  # it was driving
        loop.drivers.motor.zero()
        assert rig.torque_nm(0.25) == 0.0 and rig.last_raw == 2048
        loop.emulator.close()  # the pty's far end closes: the adapter is unplugged
        loop.cycle.control(loop.clock())
        assert loop.supervisor.state == FAULT
        assert "inclinometer" in (loop.supervisor.fault_reason or "")
    finally:
        for d in loop.drivers.all():
            d.close()


class TruthInclinometer(Inclinometer):
    """The emulated body angle, exact: the CAN tests need no serial line."""

    def __init__(self, emulator: Emulator, clock: VirtualClock) -> None:
        super().__init__()
        self.emulator = emulator
        self.clock = clock

    @classmethod
    def from_options(cls, options: object, ctx: DriverContext) -> TruthInclinometer:
        raise NotImplementedError

    def _read(self, sample: Sample) -> int:
        sample.value = self.emulator.body.plant.theta1
        return self.clock()


@pytest.fixture
def can_loop(tmp_path: Path) -> Iterator[tuple[Loop, CanDrive, can.BusABC]]:
    channel = f"gpcd-emu-{uuid.uuid4().hex}"
    text = f"""
drivers:
  inclinometer: {{kind: sim}}
  encoder: {{kind: can, interface: virtual, channel: {channel}, node_id: 2,
             counts_per_rev: {COUNTS_PER_REV}, heartbeat_timeout_s: 0.3, sync: true,
             nmt_start: true}}
  motor: {{kind: can, interface: virtual, channel: {channel}, node_id: 2,
           torque_constant_nm_per_a: 0.05}}
  allow_mixed: true
"""
    config = parse(text, "<can>")
    clock = VirtualClock(10**9)
    drive_bus = can.Bus(interface="virtual", channel=channel)
    options = EmulatorOptions(initial_tilt_deg=3.0, disturbances=(parse_push("1.0:0.4:0.1"),))
    drive = CanDrive(drive_bus, 2, options, torque_constant_nm_per_a=0.05)
    emulator = Emulator(config, tmp_path, options, clock=clock, can_drive=drive)
    ctx = DriverContext.from_config(config, clock)
    drivers = Drivers(TruthInclinometer(emulator, clock),
                      build(config.drivers.encoder, "encoder", ctx),  # type: ignore[arg-type]
                      build(config.drivers.motor, "motor", ctx))  # type: ignore[arg-type]
    for d in drivers.all():
        d.open()
    emulator.open()
    yield Loop(config, emulator, drivers, clock), drive, drive_bus
    for d in drivers.all():
        d.close()
    emulator.close()
    drive_bus.shutdown()


def test_can_drive_holds_through_a_push_then_heartbeat_loss_zeroes_it(
        can_loop: tuple[Loop, CanDrive, can.BusABC]) -> None:
    """The drive samples its TPDO and applies its RPDO at SYNC (transmission type 1)."""
    loop, drive, _ = can_loop
    run = Run()
    loop.run(3.0, run)
    assert loop.supervisor.state == RUNNING, loop.supervisor.fault_reason
    assert drive.state == canopen.OPERATIONAL and drive.syncs > 290  # started by nmt_start
    assert max(abs(t) for t in run.tilt_deg[100:]) > 1.0
    assert max(abs(t) for t in run.tilt_deg[-50:]) < 0.5
    assert drive.setpoint_ma != 0
    drive.beating = False  # the drive hangs: no more heartbeats
    loop.run(0.5)
    assert loop.supervisor.state == FAULT
    assert "heartbeat" in (loop.supervisor.fault_reason or "")
    assert drive.torque_nm() == 0.0  # the fault cycle's zero, applied at the next SYNC


def test_can_bus_off_is_a_fault(can_loop: tuple[Loop, CanDrive, can.BusABC]) -> None:
    loop, drive, drive_bus = can_loop
    loop.run(0.3)
    assert loop.supervisor.state == RUNNING, loop.supervisor.fault_reason
    can_id, data = canopen.encode_error_frame(canopen.ERROR_BUS_OFF)
    drive_bus.send(can.Message(arbitration_id=can_id, data=data, is_error_frame=True,
                               is_extended_id=False))
    loop.run(0.01)
    assert loop.supervisor.state == FAULT
    assert "bus-off" in (loop.supervisor.fault_reason or "")


PUSH_AT_S = 3.5


def wait_for(predicate: Callable[[], bool], what: str, procs: list[subprocess.Popen[str]],
             timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        for proc in procs:
            if proc.poll() is not None:
                raise AssertionError(f"{what}: a process exited {proc.returncode}: "
                                     f"{proc.communicate()[1]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: timed out")
        time.sleep(0.05)


def assert_held_through_the_push(rows: list[list[float]]) -> None:
    """The emulator's truth rows of a daemon's run: engaged before the push at PUSH_AT_S, moved
    by it, upright again in the last second."""
    released = next(r[0] for r in rows if r[6] == 0)
    assert released < PUSH_AT_S, "the daemon never engaged before the push"
    after_push = [abs(math.degrees(r[1])) for r in rows if PUSH_AT_S <= r[0] < PUSH_AT_S + 1]
    end = rows[-1][0]
    last_second = [abs(math.degrees(r[1])) for r in rows if r[0] > end - 1.0]
    assert max(after_push) > 1.0  # the push moved it
    assert max(last_second) < 0.5  # and the daemon brought it back upright


def truth_rows(path: Path) -> list[list[float]]:
    lines = path.read_text().splitlines()[1:]
    return [[float(x) for x in line.split(",")] for line in lines if line.count(",") == 6]


def test_daemon_holds_the_emulated_pendulum_across_processes(tmp_path: Path) -> None:
    """Issue 4's acceptance: gpcd start on serial + counter + iio-dac drivers, against gpcd
    emulate with line noise and bad checksums and a 16-bit wrapping counter, holds the pendulum
    through a push; SIGTERM ends it within a second and leaves the DAC at 0 V."""
    rig, truth = tmp_path / "rig.yaml", tmp_path / "truth.csv"
    emulator = subprocess.Popen(
        [*GPCD, "emulate", "--write-config", str(rig), "--truth", str(truth),
         "--initial-tilt-deg", "3", "--push", f"{PUSH_AT_S}:0.5:0.1", "--line-noise", "0.03",
         "--bad-checksums", "0.03", "--dir", str(tmp_path / "sys")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [emulator]
    try:
        wait_for(rig.exists, "gpcd emulate writes its config", procs)
        data = yaml.safe_load(rig.read_text())
        telemetry = tmp_path / "telemetry.csv"
        data["runtime"] = {"runtime_dir": str(tmp_path / "run"),
                           "state_dir": str(tmp_path / "state"),
                           "telemetry": {"path": str(telemetry)}}
        # The emulator runs unprivileged beside the daemon's SCHED_FIFO loop on two noisy
        # cores: a late frame from it is the test's noise, not the drivers' fault.
        data["safety"]["sensor_timeout_s"] = 0.2
        config = tmp_path / "daemon.yaml"
        config.write_text(yaml.safe_dump(data))
        daemon = subprocess.Popen([*GPCD, "start", "--config", str(config)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(daemon)
        wait_for(lambda: any(r[0] > PUSH_AT_S + 2.5 for r in truth_rows(truth)),
                 "the emulator runs past the push", procs, timeout=60)
        rows = truth_rows(truth)  # the pendulum as the daemon held it, up to the signal
        sent = time.monotonic()
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=10)
        exit_s = time.monotonic() - sent
        out, err = daemon.communicate()
        assert daemon.returncode == 0, err
        assert exit_s < 1.0
        dac = Path(data["drivers"]["motor"]["path"])
        assert int(dac.read_text().split()[0]) == 2048  # (2048 − 2048) × scale = 0 V
        time.sleep(0.1)
        assert truth_rows(truth)[-1][5] == 0.0  # the emulated wheel feels no torque
        assert_held_through_the_push(rows)
        assert abs(rows[-1][2]) < 0.1
        recorded = read_run(telemetry, ("state", "u", "bad_bytes"))
        assert recorded["state"][-1] == "stopping" and recorded["u"][-1] == 0.0
        assert int(recorded["bad_bytes"][-1]) > 0  # the line noise was seen and skipped
        assert "fault" not in set(recorded["state"])
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)


def test_the_emulated_can_drive_speaks_cia301() -> None:
    """NMT states, boot-up and heartbeat, SYNC-triggered TPDO and RPDO (type 1), event-driven
    ones (type 255), as a CANopen master other than gpcd would see them."""
    channel = f"gpcd-emu-{uuid.uuid4().hex}"
    host = can.Bus(interface="virtual", channel=channel)
    drive_bus = can.Bus(interface="virtual", channel=channel)

    def send(cob_id: int, data: bytes) -> None:
        host.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def received() -> list[tuple[int, bytes]]:
        return [(m.arbitration_id, bytes(m.data)) for m in iter(lambda: host.recv(0.0), None)]

    try:
        drive = CanDrive(drive_bus, 5, EmulatorOptions(), heartbeat_s=0.1)
        drive.boot(0)
        drive.serve(0, 0.0)
        assert received() == [(0x705, b"\x00")]  # boot-up; pre-operational from now
        send(canopen.RPDO1 + 5, canopen.encode_int(900, "int16"))
        send(canopen.SYNC, b"")
        drive.serve(100_000_000, 0.0)
        assert received() == [(0x705, b"\x7f")] and drive.setpoint_ma == 0  # no PDO yet
        send(canopen.NMT, canopen.encode_nmt(canopen.NMT_START, 5))
        send(canopen.RPDO1 + 5, canopen.encode_int(1000, "int16"))
        drive.serve(110_000_000, 0.0)
        assert drive.state == canopen.OPERATIONAL and drive.setpoint_ma == 0  # until SYNC
        send(canopen.SYNC, b"")
        drive.serve(120_000_000, 2 * math.pi)  # the wheel at one turn when SYNC comes
        assert drive.setpoint_ma == 1000
        assert received() == [(0x185, canopen.encode_int(COUNTS_PER_REV, "int32"))]
        send(canopen.NMT, canopen.encode_nmt(0x02, 6))  # another node's stop
        drive.serve(130_000_000, 0.0)
        assert drive.state == canopen.OPERATIONAL
        send(canopen.NMT, canopen.encode_nmt(0x02, 0))  # stop all: no current, no PDO
        send(canopen.SYNC, b"")
        drive.serve(250_000_000, 0.0)
        assert drive.setpoint_ma == 0 and received() == [(0x705, b"\x04")]
        events = CanDrive(drive_bus, 5, EmulatorOptions(), tpdo_type=EVENT_DRIVEN,
                          rpdo_type=EVENT_DRIVEN, event_timer_s=0.001)
        events.state = canopen.OPERATIONAL
        send(canopen.RPDO1 + 5, canopen.encode_int(-40, "int16"))
        for t in range(0, 5_000_000, 500_000):
            events.serve(t, 0.0)
        assert events.setpoint_ma == -40 and events.tpdos == 5  # at once; every 1 ms
    finally:
        host.shutdown()
        drive_bus.shutdown()


def test_emulate_refuses_a_missing_folder_and_prints_json(tmp_path: Path) -> None:
    """Issue 8 items 12 and 14 for emulate: --json, and exit 2 naming a missing folder."""
    missing = tmp_path / "nowhere" / "rig.yaml"
    bad = subprocess.run([*GPCD, "emulate", "--write-config", str(missing), "--duration", "1"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and str(missing.parent) in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
    out = subprocess.run([*GPCD, "emulate", "--config", str(ROOT / "config" / "lqr.yaml"),
                          "--json", "--duration", "0.2"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["can"] is None and summary["inclinometer_port"].startswith("/dev/")
    emitted = parse(summary["config"], "<emitted>")
    assert emitted.controller.kind == "lqr"  # item 17, through the command line


def test_daemon_holds_the_emulated_can_drive_across_processes(tmp_path: Path) -> None:
    """Issue 8 item 4: gpcd start on a serial inclinometer and a CAN encoder and motor, against
    gpcd emulate --can (a CANopen drive on python-can's udp_multicast bus, SYNC-triggered TPDO
    and RPDO) in another process: it holds through a push, and SIGTERM leaves the drive at 0."""
    port = random.Random().randrange(20_000, 60_000)  # apart from concurrent runs
    rig, truth = tmp_path / "rig.yaml", tmp_path / "truth.csv"
    emulator = subprocess.Popen(
        [*GPCD, "emulate", "--can", "--can-port", str(port), "--node-id", "3",
         "--write-config", str(rig), "--truth", str(truth), "--initial-tilt-deg", "3",
         "--push", f"{PUSH_AT_S}:0.4:0.1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [emulator]
    try:
        wait_for(rig.exists, "gpcd emulate --can writes its config", procs)
        data = yaml.safe_load(rig.read_text())
        encoder = data["drivers"]["encoder"]
        assert (encoder["kind"], encoder["interface"], encoder["port"], encoder["sync"]) == \
            ("can", "udp_multicast", port, True)
        telemetry = tmp_path / "telemetry.csv"
        data["runtime"] = {"runtime_dir": str(tmp_path / "run"),
                           "state_dir": str(tmp_path / "state"),
                           "telemetry": {"path": str(telemetry)}}
        data["safety"]["sensor_timeout_s"] = 0.2  # two noisy cores, as in the serial test
        config = tmp_path / "daemon.yaml"
        config.write_text(yaml.safe_dump(data))
        daemon = subprocess.Popen([*GPCD, "start", "--config", str(config)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(daemon)
        wait_for(lambda: any(r[0] > PUSH_AT_S + 2.5 for r in truth_rows(truth)),
                 "the emulator runs past the push", procs, timeout=60)
        rows = truth_rows(truth)
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=10)
        _, err = daemon.communicate()
        assert daemon.returncode == 0, err
        time.sleep(0.2)
        assert truth_rows(truth)[-1][5] == 0.0  # the zero and its SYNC reached the drive
        assert_held_through_the_push(rows)
        recorded = read_run(telemetry, ("state", "u", "theta2_dot"))
        assert recorded["state"][-1] == "stopping" and recorded["u"][-1] == 0.0
        assert "fault" not in set(recorded["state"])
        running = [abs(float(w)) for w, state in zip(recorded["theta2_dot"], recorded["state"])
                   if state == "running"]
        # No rate spike from a mis-stamped TPDO (item 1): the estimate's peak is the wheel's.
        true_peak = max(abs(r[4]) for r in rows)
        assert max(running) < 1.25 * true_peak + 10.0, (max(running), true_peak)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)


def test_the_emulated_drive_obeys_an_independent_canopen_master() -> None:
    """The ``canopen`` package as the master (NMT, SYNC producer, heartbeat consumer), so the
    emulated drive is checked against a CANopen stack other than gpcd's own codecs."""
    channel = f"gpcd-emu-{uuid.uuid4().hex}"
    network = canopen_stack.Network()
    network.connect(interface="virtual", channel=channel)
    node = network.add_node(5, canopen_stack.ObjectDictionary())
    states: list[int] = []
    node.nmt.add_heartbeat_callback(states.append)
    positions: list[int] = []
    network.subscribe(0x185, lambda can_id, data, stamp: positions.append(
        struct.unpack_from("<i", data)[0]))
    drive_bus = can.Bus(interface="virtual", channel=channel)
    drive = CanDrive(drive_bus, 5, EmulatorOptions(), heartbeat_s=0.02)
    stop = threading.Event()

    def serve() -> None:
        drive.boot(time.monotonic_ns())
        while not stop.is_set():
            drive.serve(time.monotonic_ns(), 1.0)  # the wheel at 1 rad
            time.sleep(0.0005)

    server = threading.Thread(target=serve)
    server.start()

    def until(predicate: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + 5.0
        while not predicate():
            assert time.monotonic() < deadline, what
            time.sleep(0.005)

    try:
        until(lambda: 0x7F in states, "a heartbeat after the boot-up")
        assert states[0] == 0 and node.nmt.state == "PRE-OPERATIONAL"
        network.sync.transmit()
        time.sleep(0.05)
        assert positions == []  # no PDO before NMT start
        node.nmt.state = "OPERATIONAL"  # canopen sends NMT start to node 5
        until(lambda: node.nmt.state == "OPERATIONAL" and states[-1] == 0x05, "operational")
        network.sync.start(0.01)  # canopen's own SYNC producer
        until(lambda: len(positions) >= 10, "TPDOs at SYNC")
        network.sync.stop()
        assert set(positions) == {round(1.0 * COUNTS_PER_REV / (2 * math.pi))}
        network.send_message(0x205, struct.pack("<h", 1234))
        time.sleep(0.05)
        assert drive.setpoint_ma == 0  # a synchronous RPDO waits for SYNC
        network.sync.transmit()
        until(lambda: drive.setpoint_ma == 1234, "the setpoint applied at SYNC")
        node.nmt.state = "STOPPED"
        until(lambda: states[-1] == 0x04, "stopped")
        assert drive.setpoint_ma == 0
    finally:
        stop.set()
        server.join()
        network.disconnect()
        drive_bus.shutdown()


def test_run_ticks_on_the_loop_in_lockstep_with_a_virtual_clock(tmp_path: Path) -> None:
    """``Emulator.run`` on :class:`gpcd.runtime.loop.Loop`: a tick per period on the virtual
    clock, whose wait jumps to the deadline; the push (a ``sim.disturbances`` impulse) lands on
    the body at its time, here on a body let go at once."""
    clock = VirtualClock(10**9)
    options = EmulatorOptions(initial_tilt_deg=0.0, disturbances=(parse_push("0.2:0.5:0.1"),))
    emulator = Emulator(Config(), tmp_path / "rig", options, clock=clock)
    emulator.open()
    try:
        emulator.body.release()
        ticks: list[int] = []

        def stop() -> bool:
            ticks.append(clock())
            return len(ticks) == 300

        emulator.run(stop, tick_s=0.001, wait=clock.sleep_until)
        assert ticks == [10**9 + k * TICK_NS for k in range(1, 301)]
        plant = emulator.body.plant
        assert plant.t == pytest.approx(0.3)
        # Upright and still until the push at 0.2 s: then it tips towards +θ1.
        assert plant.theta1 > 0.0 and plant.theta1_dot > 0.0
        assert emulator.pty.frames == 1 + 150  # at the first tick, then at 500 Hz for 0.3 s
    finally:
        emulator.close()


def test_open_rig_lays_out_and_takes_down_everything(tmp_path: Path) -> None:
    """``gpcd emulate``'s rig: a temporary folder, the truth CSV and the emulator, all closed
    and removed on the way out; a rig that cannot be laid out is a RigError."""
    from sim.emulator import RigError, open_rig

    truth = tmp_path / "truth.csv"
    with open_rig(Config(), EmulatorOptions(), truth=truth) as emulator:
        assert emulator.rig is not None and emulator.rig.counter_path.exists()
        assert truth.read_text().startswith("t,theta1,")
        folder = emulator.folder
        emulator.tick()
    assert not folder.exists() and not folder.parent.exists()
    assert emulator.pty.master == -1 and emulator.rig.count_fd == -1
    with pytest.raises(RigError, match="cannot lay out the rig"):
        with open_rig(Config(), EmulatorOptions(), truth=tmp_path / "no" / "truth.csv"):
            pass
