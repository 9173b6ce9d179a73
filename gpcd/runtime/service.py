"""The daemon's service on its drivers, in three parts the loop of :mod:`gpcd.runtime.loop` runs:

- :class:`ControlCycle`, the cycle (poll → step → motor write → telemetry record, nothing else)
  and the overrun policy;
- :class:`SlackScheduler`, what runs in the slack after the motor write, in bounded slices:
  systemd notifications, state changes and driver warnings to the log (a fault on disk first),
  the stop checks, telemetry rows to the CSV, then to the live feed's subscribers
  (:mod:`gpcd.runtime.publish`, lossy), one control-socket slice, a young-generation gc;
- :class:`gpcd.runtime.control_requests.ControlRequests`, the control socket's requests and the
  status report.

:func:`build_service` wires them for ``gpcd start`` and ``gpcd bench``.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from drivers.base import Clock
from drivers.registry import Drivers
from gpcd.config import Config, SafetyConfig
from gpcd.gpc import Gain
from gpcd.runtime import faultlatch, logs
from gpcd.runtime.control_requests import ControlRequests
from gpcd.runtime.cycle import Cycle, wire
from gpcd.runtime.loop import SPIN_NS, LoopStats
from gpcd.runtime.publish import SOCKET_FILE as FEED_FILE
from gpcd.runtime.publish import Publisher
from gpcd.runtime.sdnotify import Notifier
from gpcd.runtime.telemetry import CsvWriter
from gpcd.safety import FAULT, STATE_NAMES, STOPPING, Supervisor

SLACK_MARGIN_NS = 100_000
"""Slack work stops this long before the spin begins [ns]."""
TELEMETRY_SLICE_ROWS = 16
RING_SECONDS = 10.0
"""The telemetry ring holds this much of the run [s]: the slack between drains, with room."""
GC_INTERVAL_NS = 1_000_000_000
FLUSH_INTERVAL_NS = 1_000_000_000


class StopRequest:
    """Why the daemon is stopping, or None. Set from signal handlers, so a plain attribute."""

    __slots__ = ("reason",)

    def __init__(self) -> None:
        self.reason: str | None = None

    def request(self, why: str) -> None:
        """Stop after the next cycle, which runs at zero torque in state "stopping"."""
        if self.reason is None:
            self.reason = why


def attempt(log: Any, what: str, action: Callable[[], object]) -> bool:
    """Run one step of an exit path; a failure is logged and never skips the next step."""
    try:
        action()
        return True
    except BaseException as exc:  # noqa: BLE001 - the process is ending: report, go on
        log.error(f"{what} failed", error=repr(exc))
        return False


class ControlCycle:
    """The loop's cycle and overrun policy: no allocation of containers, no I/O but the
    drivers', no logging. An exception in the cycle is a fault at zero torque this cycle, kept
    in :attr:`failure` for the slack to log."""

    def __init__(self, work: Cycle, clock: Clock, stop: StopRequest, safety: SafetyConfig,
                 period_s: float) -> None:
        self.work = work
        self.supervisor = work.supervisor
        self.clock = clock
        self.stop = stop
        self.max_overruns = safety.max_overruns
        self.stall_periods = max(1, math.ceil(safety.sensor_timeout_s / period_s))
        self.first_deadline_ns: int | None = None
        self.failure: BaseException | None = None
        """The first exception caught in the cycle or the slack."""
        self.stopped = False
        """The last cycle has run: "stopping", or a fault once a stop was asked for."""

    def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
        if self.first_deadline_ns is None:
            self.first_deadline_ns = deadline_ns
        if self.stop.reason is not None:
            self.supervisor.stop()
        work = self.work
        try:
            work.control(wake_ns)
        except Exception as exc:  # a bug or a driver that raised: a fault, at zero, this cycle
            self.failed("internal error in the cycle", exc)
            try:
                work.motor.zero()
            except Exception:  # the fault is latched; the exit path zeroes again
                pass
            work.u_nm = 0.0
        work.record(index, (deadline_ns - self.first_deadline_ns) * 1e-9,
                    (wake_ns - deadline_ns) * 1e-3, (self.clock() - wake_ns) * 1e-3)
        if self.supervisor.state == STOPPING or (
                self.stop.reason is not None and self.supervisor.state == FAULT):
            self.stopped = True

    def failed(self, where: str, exc: BaseException) -> None:
        """Latch ``exc`` as a fault, keeping the first one for the log."""
        self.supervisor.latch(f"{where}: {exc!r}")
        if self.failure is None:
            self.failure = exc

    def on_overrun(self, in_row: int, skipped: int) -> None:
        """Too many overruns in a row, or one stall as long as the sensor timeout, is a fault:
        the motor held a stale command meanwhile."""
        if in_row > self.max_overruns:
            self.supervisor.latch(f"{in_row} overruns in a row")
        elif skipped >= self.stall_periods:
            self.supervisor.latch(f"the loop stalled for {skipped} periods")


class ChangeLog:
    """Logs, in the slack, what changed since the last slice: the supervisor's state (a fault
    goes to the state folder first, so a failing log sink cannot cost the latch) and each
    driver's :attr:`~drivers.base.Driver.warning`."""

    def __init__(self, supervisor: Supervisor, drivers: Drivers, state_dir: Path | None,
                 log: Any) -> None:
        self.supervisor = supervisor
        self.drivers = drivers.all()
        self.state_dir = state_dir
        self.log = log
        self.last_state = supervisor.state
        self.warnings: list[str | None] = [None] * len(self.drivers)
        """The warnings last logged: one present at start is logged at the first slice."""
        self.latch_unsaved = False
        """A latched fault could not be written to the state directory: the exit path then
        keeps the running marker, so the next start assumes the worst."""

    def check(self) -> None:
        self.check_state()
        warnings = self.warnings
        for i, d in enumerate(self.drivers):
            w = d.warning
            if w != warnings[i]:
                if w is None:
                    self.log.info("driver warning cleared", role=d.role, previous=warnings[i])
                else:
                    self.log.warning("driver warning", role=d.role, warning=w)
                warnings[i] = w

    def check_state(self) -> None:
        """Log a change of state; a fault is persisted first."""
        if self.supervisor.state != self.last_state:
            self._state_changed()

    def state_seen(self) -> None:
        """The present state needs no event (a reset, which the operator asked for)."""
        self.last_state = self.supervisor.state

    def _state_changed(self) -> None:
        sup = self.supervisor
        old, self.last_state = self.last_state, sup.state
        if sup.state == FAULT:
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


class SlackScheduler:
    """The loop's slack: bounded slices, each checked against the time left before the next
    deadline's spin. An exception here is a fault at zero torque; the loop goes on, so status
    stays answerable."""

    def __init__(self, control: ControlCycle, changes: ChangeLog, requests: ControlRequests,
                 writer: CsvWriter | None, notifier: Notifier, log: Any, *,
                 period_s: float, end_ns: int | None = None,
                 on_ready: Callable[[], None] | None = None,
                 publisher: Publisher | None = None) -> None:
        self.control = control
        self.changes = changes
        self.requests = requests
        self.writer = writer
        self.publisher = publisher
        self.notifier = notifier
        self.log = log
        self.period_s = period_s
        self.end_ns = end_ns
        self.on_ready = on_ready
        self.clock = control.clock
        self.stop = control.stop
        self.ready = False
        self.failure_logged = False
        self.stop_announced = False
        self.last_flush_ns = self.last_gc_ns = self.clock()

    def slack(self, next_deadline_ns: int) -> bool:
        try:
            return self._slack(next_deadline_ns)
        except Exception as exc:  # keep looping, at zero torque: status stays answerable
            self.control.failed("internal error in the slack", exc)
            return not self.control.stopped

    def _slack(self, next_deadline_ns: int) -> bool:
        clock = self.clock
        budget_end = next_deadline_ns - SPIN_NS - SLACK_MARGIN_NS
        now = clock()
        if not self.ready:
            self._ready()
        self.notifier.tick(now)
        self.changes.check()  # a latched fault goes to disk before anything is logged of it
        failure = self.control.failure
        if failure is not None and not self.failure_logged:
            self.failure_logged = True
            self.log.error("internal error", error=repr(failure), exc_info=failure)
        if self.end_ns is not None and now >= self.end_ns:
            self.stop.request("duration reached")
        if self.stop.reason is not None and not self.stop_announced:
            self.stop_announced = True
            self.notifier.stopping()
            self.log.info("stopping", reason=self.stop.reason)
        if self.control.stopped:
            return False
        writer = self.writer
        if writer is not None and writer.error is None:
            self._telemetry(writer, now, budget_end)
        publisher = self.publisher  # after the CSV: the lossless record has the slack first
        if publisher is not None and clock() < budget_end:
            publisher.publish(now, budget_end)
        if clock() < budget_end:
            self.requests.serve(now)
        if now - self.last_gc_ns > GC_INTERVAL_NS and clock() < budget_end:
            # the collector is disabled (gpcd.runtime.rt): sweep the young cycles the slack's
            # JSON and logging leave behind, a generation-0 pass of a few microseconds
            gc.collect(0)
            self.last_gc_ns = now
        return True

    def _ready(self) -> None:
        self.ready = True
        self.notifier.ready()
        self.log.info("running", state=self.control.supervisor.state_name,
                      period_s=self.period_s)
        if self.on_ready is not None:
            self.on_ready()

    def _telemetry(self, writer: CsvWriter, now: int, budget_end: int) -> None:
        """Rows to the CSV until the budget ends, a flush a second; a full or vanished disk
        stops the file (its status says why), never the balancing."""
        clock = self.clock
        try:
            while clock() < budget_end and writer.drain(TELEMETRY_SLICE_ROWS):
                pass
            if now - self.last_flush_ns > FLUSH_INTERVAL_NS and clock() < budget_end:
                writer.flush()
                self.last_flush_ns = now
        except OSError as exc:
            writer.fail(exc)
            self.log.error("telemetry stopped", path=str(writer.path), error=writer.error,
                           detail=str(exc))


class DaemonService:
    """The loop's service (:meth:`cycle` of :class:`ControlCycle`, :meth:`slack` of
    :class:`SlackScheduler`) and what it holds open: the telemetry file, the control socket
    and the live feed's socket, closed by :meth:`close`."""

    def __init__(self, control: ControlCycle, scheduler: SlackScheduler,
                 requests: ControlRequests, stats: LoopStats, log: Any) -> None:
        self.control = control
        self.scheduler = scheduler
        self.requests = requests
        self.stats = stats
        self.log = log
        self.cycle = control.cycle
        self.slack = scheduler.slack
        self.on_overrun = control.on_overrun

    @property
    def writer(self) -> CsvWriter | None:
        return self.scheduler.writer

    def close(self) -> None:
        """Write the pending telemetry and close it, then the control socket and the live
        feed; each attempted."""
        writer = self.writer
        if writer is not None:
            attempt(self.log, "telemetry close", writer.close)
        attempt(self.log, "control socket close", self.requests.close)
        publisher = self.scheduler.publisher
        if publisher is not None:
            attempt(self.log, "live feed close", publisher.close)


def build_service(config: Config, drivers: Drivers, supervisor: Supervisor, clock: Clock, *,
                  gain: Gain, telemetry_path: Path | None, socket_path: Path | None,
                  state_dir: Path | None, notifier: Notifier | None = None,
                  log: Any = None, stop: StopRequest | None = None, end_ns: int | None = None,
                  on_ready: Callable[[], None] | None = None, dry_run: bool = False,
                  stats: LoopStats | None = None) -> DaemonService:
    """The daemon's service on ``drivers``: the wiring of :func:`gpcd.runtime.cycle.wire`, its
    telemetry CSV at ``telemetry_path``, its control socket at ``socket_path`` and the live
    feed (:mod:`gpcd.runtime.publish`) beside it (each None: none). One wiring for
    ``gpcd start``, ``gpcd bench`` and the tests."""
    period_s = config.controller.period_s
    log = log if log is not None else logs.get()
    stats = stats if stats is not None else LoopStats(round(period_s * 1e9))
    work = wire(config, drivers, gain, supervisor,
                ring_rows=max(64, round(RING_SECONDS / period_s)), now_ns=clock(), realtime=True)
    control = ControlCycle(work, clock, stop if stop is not None else StopRequest(),
                           config.safety, period_s)
    changes = ChangeLog(supervisor, drivers, state_dir, log)
    t = config.runtime.telemetry
    with ExitStack() as undo:  # a socket that cannot be bound closes the telemetry file
        writer = None
        if telemetry_path is not None:
            writer = CsvWriter(telemetry_path, work.ring, max_bytes=t.max_bytes, keep=t.keep,
                               guarded=True)
            undo.callback(writer.close)
        requests = ControlRequests(config, control, drivers, stats, writer, changes,
                                   socket_path=socket_path, state_dir=state_dir,
                                   dry_run=dry_run)
        undo.callback(requests.close)
        publisher = None
        if socket_path is not None:
            publisher = Publisher(
                socket_path.with_name(FEED_FILE), work.ring, clock, period_s,
                {"u_max_nm": config.motor.torque_limit_nm,
                 "arming": config.safety.arming, "config": config.source},
                lambda: control.first_deadline_ns)
            requests.publisher = publisher
        undo.pop_all()
    scheduler = SlackScheduler(control, changes, requests, writer,
                               notifier if notifier is not None else Notifier.from_environ({}),
                               log, period_s=period_s, end_ns=end_ns, on_ready=on_ready,
                               publisher=publisher)
    return DaemonService(control, scheduler, requests, stats, log)
