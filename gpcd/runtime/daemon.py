"""The control daemon, ``gpcd start``: open, run, shut down, in this process.

:meth:`_Daemon.open` takes, in order, the pid file, the drivers (opened and zeroed by
:meth:`drivers.registry.Drivers.opened`), the state folder with its fault latch and running
marker, the service of :mod:`gpcd.runtime.service` (the loop's cycle and slack, the telemetry
file, the control socket) and the real-time settings, each undo registered on one ExitStack as
it is taken. :meth:`_Daemon.run` runs the loop until a stop. The shutdown is the stack
unwinding, every step attempted and logged: the service closed, the motor zeroed and the
drivers closed, then the zero's outcome (``motor.zero_failed``: exit 3 and a latch), systemd
told, the running marker cleared unless a latch is not on disk, the pid file released.
"""

from __future__ import annotations

import dataclasses
import faulthandler
import os
import signal
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, ExitStack
from dataclasses import dataclass
from types import FrameType, TracebackType
from typing import Any

from drivers.base import DriverContext, DriverError
from drivers.registry import build_all
from gpcd.config import Config
from gpcd.errors import EXIT_FAULT, EXIT_OK
from gpcd.gain import gain_for
from gpcd.runtime import faultlatch, logs, paths, rt, safefile
from gpcd.runtime.clock import HeldClock
from gpcd.runtime.loop import Loop, sleep_then_spin
from gpcd.runtime.pidfile import PidFile
from gpcd.runtime.sdnotify import Notifier
from gpcd.runtime.service import DaemonService, StopRequest, attempt, build_service
from gpcd.safety import FAULT, Supervisor


@dataclass(frozen=True)
class Options:
    duration_s: float | None = None
    dry_run: bool = False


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
    return _Daemon(config, options, stop, on_ready).main()


class _ExitLogged:
    """``manager`` entered; an error its exit raises is logged, not raised (the process is
    ending), and kept in :attr:`failed`; the body's own error goes on."""

    def __init__(self, manager: AbstractContextManager[Any], log: Any, what: str) -> None:
        self.manager = manager
        self.log = log
        self.what = what
        self.entered = False
        self.failed = False

    def __enter__(self) -> Any:
        value = self.manager.__enter__()
        self.entered = True
        return value

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        try:
            return bool(self.manager.__exit__(exc_type, exc, tb))
        except BaseException as error:  # noqa: BLE001 - the process is ending: report, go on
            self.failed = True
            self.log.error(f"{self.what} failed", error=repr(error))
            return False


class _Daemon:
    """One run of the daemon; see the module docstring. Bad input (ConfigError, an unstable
    gain) is refused when built, before any device or file is touched."""

    def __init__(self, config: Config, options: Options, stop: StopRequest,
                 on_ready: Callable[[], None] | None) -> None:
        self.clock = HeldClock()
        # a loop stalled until the watchdog's SIGABRT leaves its Python stack in the journal
        faulthandler.enable()
        if options.dry_run:
            config = dataclasses.replace(config, drivers=config.drivers.without_motor())
        self.config = config
        self.options = options
        self.stop = stop
        self.on_ready = on_ready
        self.runtime = paths.runtime_dir(config.runtime)
        self.state = paths.state_dir(config.runtime)
        self.gain = gain_for(config)  # an unstable gain is refused before any device is touched
        self.drivers = build_all(DriverContext.from_config(config, self.clock))
        self.log = logs.get()
        self.notifier = Notifier(None)
        self.drivers_exit = _ExitLogged(self.drivers.opened(), self.log, "drivers close")
        self.supervisor: Supervisor | None = None
        self.service: DaemonService | None = None
        self.status = EXIT_FAULT
        self.phase = "start"
        """Where a zero that did not go out happened: "start" or "stop", for the latch."""
        self.zero_raised = False
        self.marked = False
        self.unsaved = False
        """A latch that should be on disk is not: keep the running marker."""

    def main(self) -> int:
        """Open, run, shut down; returns the exit status (0, or 3 after a fault)."""
        pidfile = PidFile(self.runtime / paths.PID_FILE)
        pidfile.acquire()
        with ExitStack() as stack:
            stack.callback(attempt, self.log, "pid file release", pidfile.release)
            self.notifier = Notifier.from_environ()
            stack.callback(self.shutdown)  # once the drivers are zeroed and closed
            self.open(stack)
            self.run()
        service = self.service
        if service is not None:
            self.log.info("stopped", cycles=service.stats.cycles,
                          overruns=service.stats.overruns,
                          state=service.control.supervisor.state_name, exit_status=self.status)
        return self.status

    def open(self, stack: ExitStack) -> None:
        config, log, state, clock = self.config, self.log, self.state, self.clock
        motor = stack.enter_context(self.drivers_exit).motor
        if motor.fault_reason is not None or motor.zero_failed:
            raise DriverError(f"the motor cannot be zeroed: "
                              f"{motor.fault_reason or 'the write failed'}")
        state.mkdir(parents=True, exist_ok=True)
        safefile.check_folder(state)  # another account's folder could hold planted links
        latched = faultlatch.load(state)
        left_behind = faultlatch.mark_running(state)
        self.marked = True
        if left_behind and latched is None:
            latched = faultlatch.UNCLEAN_END
            self.unsaved = True
            faultlatch.persist(state, latched)
            self.unsaved = False
        self.supervisor = Supervisor(armed=config.safety.arming == "auto",
                                     fault_reason=None if latched is None
                                     else f"latched from an earlier run: {latched}")
        tpath = paths.telemetry_path(config.runtime.telemetry.path)
        duration = self.options.duration_s
        self.service = build_service(
            config, self.drivers, self.supervisor, clock, gain=self.gain, telemetry_path=tpath,
            socket_path=self.runtime / paths.SOCKET_FILE, state_dir=state,
            notifier=self.notifier, log=log, stop=self.stop,
            end_ns=None if duration is None else clock() + round(duration * 1e9),
            on_ready=self.on_ready, dry_run=self.options.dry_run)
        stack.callback(self.service.close)
        log.info("starting", config=config.source, pid=os.getpid(), runtime_dir=str(self.runtime),
                 state=self.supervisor.state_name, fault=self.supervisor.fault_reason,
                 dry_run=self.options.dry_run, telemetry=str(tpath) if tpath else None)
        report = rt.apply(config.runtime.realtime)
        stack.callback(attempt, log, "realtime release", lambda: rt.release(report))
        for warning in report.warnings:
            log.warning("realtime", detail=warning)
        # pushed last, so it runs first on the way out: the motor's zero (and a synchronous
        # drive's SYNC after it) before telemetry, socket and real-time settings are released
        stack.callback(self._zero_first)
        self.phase = "stop"

    def _zero_first(self) -> None:
        self.zero_raised = not attempt(self.log, "motor zero", self.drivers.motor.zero)

    def run(self) -> None:
        """The loop until a stop; a bug outside the guarded cycle and slack is a fault."""
        service, sup, clock = self.service, self.supervisor, self.clock
        assert service is not None and sup is not None
        stats = service.stats
        loop = Loop(stats.period_ns, clock, sleep_then_spin(clock), stats, service.on_overrun)
        clock.start()
        try:
            loop.run(service)
        except Exception as exc:
            sup.latch(f"internal error: {exc!r}")
            attempt(self.log, "motor zero", self.drivers.motor.zero)  # before the closes
            self.unsaved |= not attempt(self.log, "fault latch", lambda: faultlatch.persist(
                self.state, sup.fault_reason or "internal error"))
            self.log.error("internal error", error=repr(exc), exc_info=exc)
        if service is not None:
            # a fault latched in the last slice (the slack raised after the stop) has not been
            # seen by the change log: persist it before the exit path reports it
            attempt(self.log, "fault latch", service.scheduler.changes.check_state)
            failure = service.control.failure
            if failure is not None and not service.scheduler.failure_logged:
                service.scheduler.failure_logged = True
                self.log.error("internal error", error=repr(failure), exc_info=failure)
        self.status = EXIT_FAULT if sup.state == FAULT else EXIT_OK

    def shutdown(self) -> None:
        """What follows the drivers' zero and close: the zero's outcome, systemd, the marker."""
        log, motor = self.log, self.drivers.motor
        # drivers report a failed write instead of raising: the torque may not be 0. A driver
        # that knows its sticky fault (a lost heartbeat) spared the zero says so through
        # zero_failed, and the latch keeps that fault's reason alone
        # (a sensor's close that raised is logged by the drivers' exit, and is no failed zero)
        if self.drivers_exit.entered and (self.zero_raised or motor.zero_failed):
            earlier = self.supervisor.fault_reason if self.supervisor is not None else None
            why = motor.fault_reason or "the write failed"
            at = self.phase
            reason = (f"motor not zeroed at {at}: {why}" if earlier is None
                      else f"{earlier}; then the motor was not zeroed at {at}: {why}")
            self.unsaved |= not attempt(log, "fault latch",
                                        lambda: faultlatch.persist(self.state, reason))
            log.error("motor not zeroed", reason=why)
            self.status = EXIT_FAULT
        service = self.service
        if service is None or not service.scheduler.stop_announced:
            attempt(log, "notify", self.notifier.stopping)
        if service is not None:
            self.unsaved |= service.scheduler.changes.latch_unsaved
        attempt(log, "notify close", self.notifier.close)
        if self.marked and not self.unsaved:
            # the exit path ran: the next start need not assume the worst
            attempt(log, "running marker", lambda: faultlatch.clear_running(self.state))
        elif self.marked:
            log.error("running marker kept: a latched fault is not on disk")
