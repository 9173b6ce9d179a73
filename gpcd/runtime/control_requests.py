"""What the daemon answers on its control socket (:mod:`gpcd.runtime.control_socket`):
``status`` (the report of ``gpcd status``), ``stop``, ``arm`` and ``reset``.

Served in the loop's slack, one request per slice; ``arm`` and ``reset`` are idempotent (a
no-op answers ok with ``"changed": false``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.registry import Drivers
from gpcd.config import ROLES, Config
from gpcd.runtime import faultlatch, logs
from gpcd.runtime.control_socket import ControlServer
from gpcd.runtime.loop import LoopStats, percentiles
from gpcd.runtime.telemetry import CsvWriter
from gpcd.safety import FAULT, STOPPING

if TYPE_CHECKING:
    from gpcd.runtime.publish import Publisher
    from gpcd.runtime.service import ChangeLog, ControlCycle

STATUS_WINDOW = 4096
"""Cycles over which status reports latency percentiles."""


class ControlRequests:
    """Answers requests about, and to, the running daemon; listens on ``socket_path`` (None:
    no socket, requests go to :meth:`handle` directly)."""

    def __init__(self, config: Config, control: ControlCycle, drivers: Drivers,
                 stats: LoopStats, writer: CsvWriter | None, changes: ChangeLog, *,
                 socket_path: Path | None, state_dir: Path | None, dry_run: bool) -> None:
        self.config = config
        self.control = control
        self.supervisor = control.supervisor
        self.work = control.work
        self.drivers = drivers
        self.stats = stats
        self.writer = writer
        self.changes = changes
        self.state_dir = state_dir
        self.dry_run = dry_run
        self.clock = control.clock
        self.started_ns = self.clock()
        self.answers: dict[str, Callable[[], dict[str, Any]]] = {
            "status": self._status, "stop": self._stop, "arm": self._arm, "reset": self._reset}
        self.server = None if socket_path is None else ControlServer(socket_path, self.handle)
        self.publisher: Publisher | None = None
        """The live feed, when the service has one (its counters in the status)."""

    def serve(self, now_ns: int) -> None:
        """One bounded slice of the socket's work."""
        if self.server is not None:
            self.server.serve_once(now_ns)

    def close(self) -> None:
        if self.server is not None:
            self.server.close()

    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        answer = self.answers.get(request["cmd"])
        if answer is None:
            return {"ok": False, "error": f"unknown command {request['cmd']!r}"}
        return answer()

    def _status(self) -> dict[str, Any]:
        return {"ok": True, **self.status()}

    def _stop(self) -> dict[str, Any]:
        """The state it stops from: "fault" stays, anything else ends "stopping"."""
        sup = self.supervisor
        self.control.stop.request("gpcd stop")
        return {"ok": True, "pid": os.getpid(), "state": sup.state_name,
                "fault_reason": sup.fault_reason}

    def _arm(self) -> dict[str, Any]:
        sup = self.supervisor
        if sup.state == FAULT:
            return {"ok": False, "error": f"in fault ({sup.fault_reason}): gpcd reset first"}
        if not sup.arm():
            if sup.state == STOPPING:
                return {"ok": False, "error": "cannot arm: the daemon is stopping"}
            return {"ok": True, "state": sup.state_name, "changed": False}
        return {"ok": True, "state": sup.state_name}

    def _reset(self) -> dict[str, Any]:
        sup = self.supervisor
        if sup.state != FAULT:
            return {"ok": True, "state": sup.state_name, "changed": False}
        if self.state_dir is not None:  # the disk first: a latch that stays must keep the fault
            try:
                faultlatch.clear(self.state_dir)
            except OSError as exc:
                return {"ok": False, "error": f"the fault latch in {self.state_dir} cannot be "
                                              f"cleared: {exc.strerror or exc}"}
        sup.reset()
        self.work.step.reset(self.clock())
        self.changes.state_seen()
        return {"ok": True, "state": sup.state_name}

    def status(self) -> dict[str, Any]:
        """The report of ``gpcd status --json`` (DESIGN.md's keys, and more)."""
        st = self.stats
        first = max(0, st.cycles - STATUS_WINDOW)  # only the cycles written so far
        theta1 = self.work.step.theta1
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
            "torque_nm": self.work.u_nm,
            "qp_fallbacks": None if self.work.step.law is None else self.work.step.qp_fallbacks,
            "dry_run": self.dry_run,
            "uptime_s": round((self.clock() - self.started_ns) * 1e-9, 3),
            "period_s": self.config.controller.period_s,
            "pid": os.getpid(),
            "config": self.config.source,
            "control_refused": 0 if self.server is None else self.server.refused,
            "log_dropped": logs.dropped(),
            "telemetry": self._telemetry_status(),
            "monitor": None if self.publisher is None else self.publisher.status(),
            "drivers": {role: {"kind": self.config.drivers.spec(role).kind,
                               **d.counters(), "bad_bytes": d.bad_bytes,
                               "warning": d.warning}
                        for role, d in zip(ROLES, self.drivers.all())},
        }

    def _telemetry_status(self) -> dict[str, Any] | None:
        """None when no telemetry file is configured; else the file, the rows written, the
        rows lost, and ``error``: None while writing, the errno name (``"ENOSPC"``) once a
        write error stopped it."""
        w = self.writer
        if w is None:
            return None
        return {"path": str(w.path), "rows": w.next_row, "lost": w.lost_rows(),
                "error": w.error}
