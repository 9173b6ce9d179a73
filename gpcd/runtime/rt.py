"""Real-time settings for the control-loop thread (DESIGN.md, "The loop").

:func:`apply`, called on the loop thread once the daemon has started, asks for
``runtime.realtime``: the thread pinned to ``cpu``, the garbage collector collected, frozen and
disabled, all memory locked (``mlockall``), and SCHED_FIFO at ``priority`` for this one thread.
A refused setting becomes one warning line in the :class:`RealtimeReport` and the daemon runs on
without it. :func:`release` undoes what is worth undoing when the loop ends.

Linux schedules threads, not processes: ``sched_setscheduler(2)`` and ``sched_setaffinity(2)``
with pid 0 act on the calling thread only (checked here: a thread that sets SCHED_FIFO on pid 0
leaves the main thread SCHED_OTHER). The settings are applied to the thread's native id, which
says so and lets :func:`release` run on another thread. This is also why the systemd unit has
no ``CPUSchedulingPolicy=``, which would make every thread of the process FIFO.
"""

from __future__ import annotations

import ctypes
import gc
import os
import platform
import resource
import threading
from dataclasses import dataclass

from gpcd.config import RealtimeConfig

CAP_IPC_LOCK = 14
"""Bit of CAP_IPC_LOCK in the capability sets of /proc/self/status (linux/capability.h)."""

# <sys/mman.h>: 1 and 2 on x86, Arm, RISC-V; alpha, powerpc and sparc use other values.
if platform.machine().startswith(("alpha", "ppc", "powerpc", "sparc")):
    MCL_CURRENT, MCL_FUTURE = 0x2000, 0x4000
else:
    MCL_CURRENT, MCL_FUTURE = 1, 2

_libc = ctypes.CDLL(None, use_errno=True)


@dataclass(frozen=True)
class RealtimeReport:
    """What :func:`apply` obtained, what it was refused, and what :func:`release` restores."""

    thread_id: int
    """Native id of the thread the scheduling settings apply to."""
    fifo_priority: int | None = None
    """SCHED_FIFO priority now in force on that thread; None if not requested or refused."""
    previous_policy: int = os.SCHED_OTHER
    previous_priority: int = 0
    memory_locked: bool = False
    """``mlockall(MCL_CURRENT | MCL_FUTURE)`` succeeded."""
    cpu: int | None = None
    """The CPU the thread is pinned to; None if not requested or refused."""
    previous_cpus: frozenset[int] = frozenset()
    gc_frozen: bool = False
    """``gc.collect(); gc.freeze(); gc.disable()`` done."""
    warnings: tuple[str, ...] = ()
    """One line per refused setting, for the caller to log once each."""

    @property
    def applied(self) -> tuple[str, ...]:
        """Short names of the settings in force, e.g. ``("cpu 1", "gc frozen", "mlockall",
        "SCHED_FIFO 80")``, for one log line."""
        names = []
        if self.cpu is not None:
            names.append(f"cpu {self.cpu}")
        if self.gc_frozen:
            names.append("gc frozen")
        if self.memory_locked:
            names.append("mlockall")
        if self.fifo_priority is not None:
            names.append(f"SCHED_FIFO {self.fifo_priority}")
        return tuple(names)


def apply(cfg: RealtimeConfig) -> RealtimeReport:
    """Apply ``cfg`` to the calling thread (the loop thread) and the process; never raises for a
    refused setting. Nothing is done when ``cfg.enabled`` is false.

    The order matters: pinning first, so that everything after runs on the loop's CPU; the
    collection before locking, so that garbage is not locked; SCHED_FIFO last, so that faulting
    in a hundred megabytes for ``mlockall`` does not hold a CPU at real-time priority.
    """
    tid = threading.get_native_id()
    if not cfg.enabled:
        return RealtimeReport(thread_id=tid)
    warnings: list[str] = []
    previous_cpus = frozenset(os.sched_getaffinity(tid))
    cpu = _pin(tid, cfg.cpu, previous_cpus, warnings) if cfg.cpu is not None else None
    gc.collect()
    gc.freeze()
    gc.disable()
    locked = _lock_memory(warnings) if cfg.lock_memory else False
    previous_policy = os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK
    previous_priority = os.sched_getparam(tid).sched_priority
    fifo = _set_fifo(tid, cfg.priority, warnings)
    return RealtimeReport(thread_id=tid, fifo_priority=fifo, previous_policy=previous_policy,
                          previous_priority=previous_priority, memory_locked=locked, cpu=cpu,
                          previous_cpus=previous_cpus, gc_frozen=True, warnings=tuple(warnings))


def release(report: RealtimeReport) -> tuple[str, ...]:
    """Undo ``report``: the thread back to its previous policy and CPUs, memory unlocked, the
    collector re-enabled. Call it on the loop thread, or while that thread still exists (a
    thread id is reused once its thread has ended). Returns warnings for what could not be
    undone; never raises."""
    warnings: list[str] = []
    tid = report.thread_id
    if report.fifo_priority is not None:
        try:
            os.sched_setscheduler(tid, report.previous_policy,
                                  os.sched_param(report.previous_priority))
        except OSError as exc:
            warnings.append(f"scheduling policy of thread {tid} not restored: {exc.strerror}")
    if report.memory_locked and _libc.munlockall() != 0:
        warnings.append(f"munlockall failed: {os.strerror(ctypes.get_errno())}")
    if report.cpu is not None:
        try:
            os.sched_setaffinity(tid, report.previous_cpus)
        except OSError as exc:
            warnings.append(f"CPU affinity of thread {tid} not restored: {exc.strerror}")
    if report.gc_frozen:
        gc.unfreeze()
        gc.enable()
    return tuple(warnings)


def _pin(tid: int, cpu: int, allowed: frozenset[int], warnings: list[str]) -> int | None:
    try:
        os.sched_setaffinity(tid, (cpu,))
    except OSError as exc:
        cpus = ",".join(str(c) for c in sorted(allowed))
        warnings.append(f"runtime.realtime.cpu {cpu} refused ({exc.strerror}): the loop thread "
                        f"runs on any of CPUs {cpus}")
        return None
    return cpu


def _lock_memory(warnings: list[str]) -> bool:
    refusal = _memlock_refusal()
    if refusal is None:
        errno = _mlockall(MCL_CURRENT | MCL_FUTURE)
        if errno == 0:
            return True
        refusal = os.strerror(errno)
    warnings.append(f"memory not locked ({refusal}): page faults may delay cycles; grant "
                    "CAP_IPC_LOCK or LimitMEMLOCK=infinity, or set "
                    "runtime.realtime.lock_memory: false")
    return False


def _memlock_refusal() -> str | None:
    """Why locking all memory would be unsafe here, or None.

    With MCL_FUTURE every later mapping is locked too: under a finite RLIMIT_MEMLOCK and
    without CAP_IPC_LOCK, the process would fail to allocate (a MemoryError in the daemon) as
    soon as it grew past the limit, hours later perhaps. Refuse up front instead.
    """
    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY or (_effective_capabilities() >> CAP_IPC_LOCK) & 1:
        return None
    return f"RLIMIT_MEMLOCK is {soft // 1024} KiB without CAP_IPC_LOCK"


def _effective_capabilities() -> int:
    """The CapEff mask of this process; 0 when /proc cannot tell."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("CapEff:"):
                    return int(line.split()[1], 16)
    except OSError:
        pass
    return 0


def _mlockall(flags: int) -> int:
    """``mlockall(flags)``; 0 or the errno."""
    if _libc.mlockall(flags) == 0:
        return 0
    return ctypes.get_errno()


def _set_fifo(tid: int, priority: int, warnings: list[str]) -> int | None:
    # SCHED_RESET_ON_FORK: a thread or process started from the loop thread begins as
    # SCHED_OTHER instead of inheriting a real-time priority it was never meant to have.
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                              os.sched_param(priority))
    except OSError as exc:
        warnings.append(f"SCHED_FIFO priority {priority} refused ({exc.strerror}): the loop "
                        f"runs at normal priority; grant CAP_SYS_NICE or LimitRTPRIO={priority}")
        return None
    return priority
