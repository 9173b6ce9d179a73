"""The control daemon: the loop of :mod:`gpcd.runtime.loop` running the controller step on drivers.

Per cycle (:meth:`ControlService.cycle`): poll → step → motor write → telemetry record, nothing
else. In the slack after it (:meth:`ControlService.slack`), in bounded slices: systemd
notifications, state-change events and the fault latch on disk, telemetry rows to the CSV, one
control-socket request, the end of ``--duration``. Every exit path writes zero torque.
"""

from __future__ import annotations

import dataclasses
import faulthandler
import gc
import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import structlog

from drivers.base import DriverContext, DriverError
from drivers.registry import Drivers, build_all
from gpcd.config import Config, DriverSpec
from gpcd.gain import gain_for
from gpcd.gpc import Gain
from gpcd.runtime import faultlatch, logs, paths, rt, safefile
from gpcd.runtime.clock import HeldClock
from gpcd.runtime.control_socket import ControlServer
from gpcd.runtime.cycle import Cycle, make_step
from gpcd.runtime.loop import SPIN_NS, Loop, LoopStats, percentiles, sleep_then_spin
from gpcd.runtime.pidfile import PidFile
from gpcd.runtime.sdnotify import Notifier
from gpcd.runtime.telemetry import CsvWriter, TelemetryRing
from gpcd.safety import FAULT, STATE_NAMES, STOPPING, Supervisor

EXIT_OK, EXIT_FAULT = 0, 3
SLACK_MARGIN_NS = 100_000
"""Slack work stops this long before the spin begins [ns]."""
TELEMETRY_SLICE_ROWS = 16
STATUS_WINDOW = 4096
"""Cycles over which status reports latency percentiles."""
RING_SECONDS = 10.0
GC_INTERVAL_NS = 1_000_000_000


@dataclass(frozen=True)
class Options:
    duration_s: float | None = None
    dry_run: bool = False


class StopRequest:
    """Why the daemon is stopping, or None. Set from signal handlers, so a plain attribute."""

    __slots__ = ("reason",)

    def __init__(self) -> None:
        self.reason: str | None = None

    def request(self, why: str) -> None:
        if self.reason is None:
            self.reason = why


class ControlService:
    """Everything the loop runs; see the module docstring for what runs where."""

    def __init__(self, config: Config, drivers: Drivers, supervisor: Supervisor,
                 clock: Any, *, writer: CsvWriter | None, ring: TelemetryRing,
                 server: ControlServer | None, notifier: Notifier, state_dir: Path | None,
                 stats: LoopStats, end_ns: int | None = None,
                 log: structlog.typing.FilteringBoundLogger | None = None,
                 gain: Gain | None = None, stop: StopRequest | None = None,
                 on_ready: Callable[[], None] | None = None, dry_run: bool = False) -> None:
        self.config = config
        self.drivers = drivers
        self.supervisor = supervisor
        self.clock = clock
        self.ring = ring
        self.writer = writer
        self.server = server
        self.notifier = notifier
        self.state_dir = state_dir
        self.stats = stats
        self.end_ns = end_ns
        self.step = make_step(config, gain if gain is not None else gain_for(config), supervisor)
        self.cycle_work = Cycle(drivers, self.step, config.motor.torque_per_volt, ring)
        self.stall_periods = max(1, math.ceil(config.safety.sensor_timeout_s
                                              / config.controller.period_s))
        self.first_deadline_ns: int | None = None
        self.stop = stop if stop is not None else StopRequest()
        self.on_ready = on_ready
        self.stop_announced = False
        self.failure: BaseException | None = None
        """The first exception caught in the cycle or the slack, logged once in the slack."""
        self.failure_logged = False
        self.stopped = False
        self.last_state = supervisor.state
        self.ready = False
        self.started_ns = clock()
        self.last_flush_ns = self.started_ns
        self.last_gc_ns = self.started_ns
        self.log = log if log is not None else logs.get()
        self.failed_writer: CsvWriter | None = None
        self.dry_run = dry_run
        self.latch_unsaved = False
        """A latched fault could not be written to the state directory: the exit path then
        keeps the running marker, so the next start assumes the worst."""
        self.step.reset(self.started_ns)

    # -- the cycle: no allocation of containers, no I/O but the drivers', no logging ----------
    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        if self.first_deadline_ns is None:
            self.first_deadline_ns = deadline_ns
        if self.stop.reason is not None:
            self.supervisor.stop()
        work = self.cycle_work
        try:
            work.control(wake_ns)
        except Exception as exc:  # a bug or a driver that raised: a fault, at zero, this cycle
            self._cycle_failed(exc)
        work.record(index, (deadline_ns - self.first_deadline_ns) * 1e-9,
                    (wake_ns - deadline_ns) * 1e-3, (self.clock() - wake_ns) * 1e-3)
        if self.supervisor.state == STOPPING or (
                self.stop.reason is not None and self.supervisor.state == FAULT):
            self.stopped = True

    def _cycle_failed(self, exc: Exception) -> None:
        self.supervisor.latch(f"internal error in the cycle: {exc!r}")
        self.cycle_work.u_nm = 0.0
        if self.failure is None:
            self.failure = exc
        try:
            self.drivers.motor.zero()
        except Exception:  # the fault is latched; the exit path zeroes again
            pass

    def on_overrun(self, in_row: int, skipped: int) -> None:
        """Too many overruns in a row, or one stall as long as the sensor timeout, is a fault:
        the motor held a stale command meanwhile."""
        if in_row > self.config.safety.max_overruns:
            self.supervisor.latch(f"{in_row} overruns in a row")
        elif skipped >= self.stall_periods:
            self.supervisor.latch(f"the loop stalled for {skipped} periods")

    # -- the slack: bounded slices, each checked against the time left -------------------------
    def slack(self, next_deadline_ns: int) -> bool:
        try:
            return self._slack(next_deadline_ns)
        except Exception as exc:  # keep looping, at zero torque: status stays answerable
            self.supervisor.latch(f"internal error in the slack: {exc!r}")
            if self.failure is None:
                self.failure = exc
            return not self.stopped

    def _slack(self, next_deadline_ns: int) -> bool:
        clock = self.clock
        budget_end = next_deadline_ns - SPIN_NS - SLACK_MARGIN_NS
        now = clock()
        if not self.ready:
            self.ready = True
            self.notifier.ready()
            self.log.info("running", state=self.supervisor.state_name,
                          period_s=self.config.controller.period_s)
            if self.on_ready is not None:
                self.on_ready()
        self.notifier.tick(now)
        if self.failure is not None and not self.failure_logged:
            self.failure_logged = True
            self.log.error("internal error", error=repr(self.failure),
                           exc_info=self.failure)
        if self.supervisor.state != self.last_state:
            self._state_changed()
        if self.end_ns is not None and now >= self.end_ns:
            self.stop.request("duration reached")
        if self.stop.reason is not None and not self.stop_announced:
            self.stop_announced = True
            self.notifier.stopping()
            self.log.info("stopping", reason=self.stop.reason)
        if self.stopped:
            return False
        if self.writer is not None:
            writer = self.writer
            try:
                while clock() < budget_end and writer.drain(TELEMETRY_SLICE_ROWS):
                    pass
                if now - self.last_flush_ns > 1_000_000_000 and clock() < budget_end:
                    writer.flush()
                    self.last_flush_ns = now
            except OSError as exc:  # a full or vanished disk must not stop the balancing
                writer.fail(exc)
                self.failed_writer, self.writer = writer, None
                self.log.error("telemetry stopped", path=str(writer.path), error=writer.error,
                               detail=str(exc))
        if self.server is not None and clock() < budget_end:
            self.server.serve_once(now)
        if now - self.last_gc_ns > GC_INTERVAL_NS and clock() < budget_end:
            # the collector is disabled (gpcd.runtime.rt): sweep the young cycles the slack's
            # JSON and logging leave behind, a generation-0 pass of a few microseconds
            gc.collect(0)
            self.last_gc_ns = now
        return True

    def _state_changed(self) -> None:
        sup = self.supervisor
        old, self.last_state = self.last_state, sup.state
        if sup.state == FAULT:
            # on disk first: a log sink that fails must not cost the latch
            error: OSError | None = None
            if self.state_dir is not None and sup.fault_reason is not None:
                try:
                    faultlatch.persist(self.state_dir, sup.fault_reason)
                except OSError as exc:
                    error = exc
                    self.latch_unsaved = True
            self.log.error("fault", reason=sup.fault_reason, previous=STATE_NAMES[old])
            if error is not None:
                self.log.error("fault latch not persisted", error=str(error))
        else:
            self.log.info("state", state=sup.state_name, previous=STATE_NAMES[old])

    def request_stop(self, why: str) -> None:
        """Stop after the next cycle, which runs at zero torque in state "stopping"."""
        self.stop.request(why)

    # -- control-socket requests ---------------------------------------------------------------
    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        cmd = request["cmd"]
        sup = self.supervisor
        if cmd == "status":
            return {"ok": True, **self.status()}
        if cmd == "stop":  # the state it stops from: "fault" stays, anything else ends "stopping"
            self.request_stop("gpcd stop")
            return {"ok": True, "pid": os.getpid(), "state": sup.state_name,
                    "fault_reason": sup.fault_reason}
        # arm and reset are idempotent: a no-op answers ok with "changed": false
        if cmd == "arm":
            if sup.state == FAULT:
                return {"ok": False, "error": f"in fault ({sup.fault_reason}): gpcd reset first"}
            if not sup.arm():
                if sup.state == STOPPING:
                    return {"ok": False, "error": "cannot arm: the daemon is stopping"}
                return {"ok": True, "state": sup.state_name, "changed": False}
            return {"ok": True, "state": sup.state_name}
        if cmd == "reset":
            if not sup.reset():
                return {"ok": True, "state": sup.state_name, "changed": False}
            if self.state_dir is not None:
                faultlatch.clear(self.state_dir)
            self.step.reset(self.clock())
            self.last_state = sup.state
            return {"ok": True, "state": sup.state_name}
        return {"ok": False, "error": f"unknown command {cmd!r}"}

    def status(self) -> dict[str, Any]:
        st = self.stats
        first = max(0, st.cycles - STATUS_WINDOW)  # only the cycles written so far
        theta1 = self.step.theta1
        return {
            "state": self.supervisor.state_name,
            "fault_reason": self.supervisor.fault_reason,
            "cycles": st.cycles,
            "overruns": st.overruns,
            "skipped_deadlines": st.skipped_deadlines,
            "late_cycles": st.late,
            "wake_latency_us": percentiles(st.latencies_us(first)),
            "work_us": percentiles(st.work_us(first)),
            "theta1_deg": math.degrees(theta1) if math.isfinite(theta1) else None,
            "torque_nm": self.cycle_work.u_nm,
            "dry_run": self.dry_run,
            "uptime_s": round((self.clock() - self.started_ns) * 1e-9, 3),
            "period_s": self.config.controller.period_s,
            "pid": os.getpid(),
            "config": self.config.source,
            "control_refused": 0 if self.server is None else self.server.refused,
            "log_dropped": logs.dropped(),
            "telemetry": self._telemetry_status(),
            "drivers": {role: {"kind": self.config.drivers.spec(role).kind,
                               **d.counters(), "bad_bytes": d.bad_bytes,
                               "warning": d.warning}
                        for role, d in zip(("inclinometer", "encoder", "motor"),
                                           self.drivers.all())},
        }

    def _telemetry_status(self) -> dict[str, Any] | None:
        """None when no telemetry file is configured; else the file, the rows written, the
        rows lost, and ``error``: None while writing, the errno name (``"ENOSPC"``) once a
        write error stopped it."""
        w = self.writer if self.writer is not None else self.failed_writer
        if w is None:
            return None
        return {"path": str(w.path), "rows": w.next_row, "lost": w.lost_rows(),
                "error": w.error}


def build_service(config: Config, drivers: Drivers, supervisor: Supervisor, clock: Any, *,
                  telemetry_path: Path | None, socket_path: Path, notifier: Notifier,
                  state_dir: Path | None, **extra: Any) -> ControlService:
    """The daemon's service on ``drivers``, with its telemetry ring and writer and its control
    socket (``service.server``): one wiring for ``gpcd start`` and ``gpcd bench``."""
    ring = TelemetryRing(max(64, round(RING_SECONDS / config.controller.period_s)),
                         with_truth=getattr(drivers.inclinometer, "truth", None) is not None)
    t = config.runtime.telemetry
    writer = None if telemetry_path is None else CsvWriter(
        telemetry_path, ring, max_bytes=t.max_bytes, keep=t.keep, guarded=True)
    stats = LoopStats(round(config.controller.period_s * 1e9))
    service = ControlService(config, drivers, supervisor, clock, writer=writer, ring=ring,
                             server=None, notifier=notifier, state_dir=state_dir, stats=stats,
                             **extra)
    try:
        service.server = ControlServer(socket_path, service.handle)
    except BaseException:
        if writer is not None:
            writer.close()
        raise
    return service


def _attempt(log: Any, what: str, action: Callable[[], object]) -> bool:
    """Run one step of the exit path; a failure is logged and never skips the next step."""
    try:
        action()
        return True
    except BaseException as exc:  # noqa: BLE001 - the process is ending: report, go on
        log.error(f"{what} failed", error=repr(exc))
        return False


def validate(config: Config) -> None:
    """Everything :func:`run` refuses as bad input (ConfigError), without touching a device."""
    gain_for(config)
    build_all(DriverContext.from_config(config, time.monotonic_ns))


def run(config: Config, options: Options) -> int:
    """Run the daemon in this process until stopped; returns the exit status (0, or 3 on fault).

    Raises ConfigError (bad input, before anything is opened), AlreadyRunning and DriverError
    (runtime failures). SIGTERM and SIGINT request a safe stop from the moment this is called
    until the motor has been zeroed and everything closed.
    """
    return run_detachable(config, options, None)


def run_detachable(config: Config, options: Options,
                   on_ready: Callable[[], None] | None) -> int:
    """:func:`run`, calling ``on_ready`` once the first cycle has run (for ``--detach``)."""
    stop = StopRequest()
    names: dict[int, str] = {signal.SIGTERM: "SIGTERM", signal.SIGINT: "SIGINT"}

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.request(names.get(signum, "signal"))

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return _run(config, options, stop, on_ready)
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _run(config: Config, options: Options, stop: StopRequest,
         on_ready: Callable[[], None] | None) -> int:
    clock = HeldClock()
    # a loop stalled until the watchdog's SIGABRT leaves its Python stack in the journal
    faulthandler.enable()
    if options.dry_run:
        config = dataclasses.replace(config, drivers=dataclasses.replace(
            config.drivers, motor=DriverSpec("none", key=config.drivers.motor.key)))
    runtime = paths.runtime_dir(config.runtime)
    state = paths.state_dir(config.runtime)
    gain = gain_for(config)  # an unstable gain is refused before any device is touched
    drivers = build_all(DriverContext.from_config(config, clock))
    pidfile = PidFile(runtime / paths.PID_FILE)
    pidfile.acquire()
    log = logs.get()
    opened: list[Any] = []
    service: ControlService | None = None
    supervisor: Supervisor | None = None
    report: rt.RealtimeReport | None = None
    notifier = Notifier.from_environ()
    status = EXIT_FAULT
    marked = False
    unsaved = False
    """A latch that should be on disk is not: keep the running marker."""
    try:
        for d in drivers.all():
            d.open()
            opened.append(d)
        drivers.motor.zero()
        if drivers.motor.fault_reason is not None or drivers.motor.zero_failed:
            raise DriverError(f"the motor cannot be zeroed: "
                              f"{drivers.motor.fault_reason or 'the write failed'}")
        state.mkdir(parents=True, exist_ok=True)
        safefile.check_folder(state)  # another account's folder could hold planted links
        latched = faultlatch.load(state)
        left_behind = faultlatch.mark_running(state)
        marked = True
        if left_behind and latched is None:
            latched = faultlatch.UNCLEAN_END
            unsaved = True
            faultlatch.persist(state, latched)
            unsaved = False
        armed = config.safety.arming == "auto"
        supervisor = Supervisor(armed=armed, fault_reason=None if latched is None
                                else f"latched from an earlier run: {latched}")
        tpath = paths.telemetry_path(config.runtime.telemetry.path)
        end_ns = None if options.duration_s is None else clock() + round(options.duration_s * 1e9)
        service = build_service(config, drivers, supervisor, clock, telemetry_path=tpath,
                                socket_path=runtime / paths.SOCKET_FILE, notifier=notifier,
                                state_dir=state, end_ns=end_ns, gain=gain, stop=stop,
                                on_ready=on_ready, dry_run=options.dry_run)
        stats = service.stats
        log.info("starting", config=config.source, pid=os.getpid(), runtime_dir=str(runtime),
                 state=supervisor.state_name, fault=supervisor.fault_reason,
                 dry_run=options.dry_run, telemetry=str(tpath) if tpath else None)
        report = rt.apply(config.runtime.realtime)
        for warning in report.warnings:
            log.warning("realtime", detail=warning)
        loop = Loop(stats.period_ns, clock, sleep_then_spin(clock), stats, service.on_overrun)
        clock.start()
        try:
            loop.run(service)
        except Exception as exc:  # a bug outside the guarded cycle and slack
            supervisor.latch(f"internal error: {exc!r}")
            sup = supervisor
            unsaved |= not _attempt(log, "fault latch", lambda: faultlatch.persist(
                state, sup.fault_reason or "internal error"))
            log.error("internal error", error=repr(exc), exc_info=exc)
        status = EXIT_FAULT if supervisor.state == FAULT else EXIT_OK
    finally:
        motor = drivers.motor
        if motor in opened:
            zeroed = _attempt(log, "motor zero", motor.zero)
            # drivers report a failed write instead of raising: the torque may not be 0. A
            # driver that knows its sticky fault (a lost heartbeat) spared the zero says so
            # through zero_failed, and the latch keeps that fault's reason alone
            if not zeroed or motor.zero_failed:
                earlier = supervisor.fault_reason if supervisor is not None else None
                why = motor.fault_reason or "the write failed"
                reason = (f"motor not zeroed at stop: {why}" if earlier is None
                          else f"{earlier}; then the motor was not zeroed at stop: {why}")
                unsaved |= not _attempt(log, "fault latch",
                                        lambda: faultlatch.persist(state, reason))
                log.error("motor not zeroed", reason=why)
                status = EXIT_FAULT
        if report is not None:
            _attempt(log, "realtime release", lambda: rt.release(report))
        if service is None or not service.stop_announced:
            _attempt(log, "notify", notifier.stopping)
        for d in reversed(opened):
            _attempt(log, f"{d.role} close", d.close)
        if service is not None:
            unsaved |= service.latch_unsaved
            for w in (service.writer, service.failed_writer):
                if w is not None:
                    _attempt(log, "telemetry close", w.close)
        if service is not None and service.server is not None:
            _attempt(log, "control socket close", service.server.close)
        _attempt(log, "notify close", notifier.close)
        if marked and not unsaved:  # the exit path ran: the next start need not assume the worst
            _attempt(log, "running marker", lambda: faultlatch.clear_running(state))
        elif marked:
            log.error("running marker kept: a latched fault is not on disk")
        _attempt(log, "pid file release", pidfile.release)
    if service is not None:
        log.info("stopped", cycles=service.stats.cycles, overruns=service.stats.overruns,
                 state=service.supervisor.state_name, exit_status=status)
    return status
