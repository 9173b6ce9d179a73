"""gpcd.runtime.rt: SCHED_FIFO on the loop thread only, mlockall, CPU affinity, the frozen
collector; each refusal one warning, then run on.

The granted paths need root (or CAP_SYS_NICE and CAP_IPC_LOCK), as on the test machine; they
run in a subprocess so that this process is neither left FIFO nor locked.
"""

from __future__ import annotations

import errno
import gc
import json
import os
import subprocess
import sys
import textwrap

import pytest

from gpcd.config import RealtimeConfig
from gpcd.runtime import rt

_CHILD = textwrap.dedent("""
    import gc, json, os, sys, threading
    from gpcd.runtime import rt
    from gpcd.config import RealtimeConfig

    def vm_locked_kib():
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmLck:"))

    def snapshot(tid):
        return {"policy": os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK,
                "priority": os.sched_getparam(tid).sched_priority,
                "main_policy": os.sched_getscheduler(os.getpid()),
                "cpus": sorted(os.sched_getaffinity(tid)),
                "main_cpus": sorted(os.sched_getaffinity(os.getpid())),
                "vmlck_kib": vm_locked_kib(), "gc_enabled": gc.isenabled(),
                "gc_frozen": gc.get_freeze_count()}

    cpu = max(os.sched_getaffinity(0))
    out = {}

    def loop_thread():
        tid = threading.get_native_id()
        report = rt.apply(RealtimeConfig(priority=42, cpu=cpu, lock_memory=True))
        out["report"] = {"warnings": report.warnings, "applied": report.applied,
                         "thread_id": report.thread_id, "tid": tid}
        out["applied"] = snapshot(tid)
        out["release_warnings"] = rt.release(report)
        out["released"] = snapshot(tid)

    t = threading.Thread(target=loop_thread)
    t.start()
    t.join()
    out["cpu"] = cpu
    json.dump(out, sys.stdout)
""")


def test_granted_settings_apply_to_the_loop_thread_only_and_are_released() -> None:
    run = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                         timeout=60, check=True)
    out = json.loads(run.stdout)
    report, applied, released = out["report"], out["applied"], out["released"]
    assert report["warnings"] == []
    assert report["thread_id"] == report["tid"]
    assert report["applied"] == [f"cpu {out['cpu']}", "gc frozen", "mlockall", "SCHED_FIFO 42"]
    # The loop thread is FIFO 42 on its CPU; the main thread of the same process is not.
    assert applied["policy"] == os.SCHED_FIFO and applied["priority"] == 42
    assert applied["main_policy"] == os.SCHED_OTHER
    assert applied["cpus"] == [out["cpu"]]
    assert applied["main_cpus"] == sorted(os.sched_getaffinity(0))
    assert applied["vmlck_kib"] > 1024  # the whole interpreter, numpy included, is locked
    assert applied["gc_enabled"] is False and applied["gc_frozen"] > 0
    assert out["release_warnings"] == []
    assert released["policy"] == os.SCHED_OTHER and released["priority"] == 0
    assert released["cpus"] == sorted(os.sched_getaffinity(0))
    assert released["vmlck_kib"] == 0
    assert released["gc_enabled"] is True and released["gc_frozen"] == 0


@pytest.fixture
def refused(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every privileged call refused as an unprivileged process would see it; records calls."""
    calls: list[str] = []

    def setscheduler(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append("sched_setscheduler")
        raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))

    def setaffinity(pid: int, cpus: object) -> None:
        calls.append("sched_setaffinity")
        raise OSError(errno.EINVAL, os.strerror(errno.EINVAL))

    def mlockall(flags: int) -> int:
        calls.append("mlockall")
        return errno.ENOMEM

    monkeypatch.setattr(rt.os, "sched_setscheduler", setscheduler)
    monkeypatch.setattr(rt.os, "sched_setaffinity", setaffinity)
    monkeypatch.setattr(rt, "_mlockall", mlockall)
    return calls


def _apply_and_release(cfg: RealtimeConfig) -> rt.RealtimeReport:
    report = rt.apply(cfg)
    assert rt.release(report) == ()
    return report


def test_each_refused_setting_is_one_warning_and_the_rest_still_applies(
        refused: list[str]) -> None:
    report = _apply_and_release(RealtimeConfig(priority=80, cpu=0, lock_memory=True))
    assert refused == ["sched_setaffinity", "mlockall", "sched_setscheduler"]
    assert len(report.warnings) == 3
    cpu, memory, fifo = report.warnings
    assert cpu.startswith("runtime.realtime.cpu 0 refused (Invalid argument)")
    assert memory.startswith("memory not locked (Cannot allocate memory)")
    assert fifo.startswith("SCHED_FIFO priority 80 refused (Operation not permitted)")
    assert all("\n" not in w for w in report.warnings)
    assert report.applied == ("gc frozen",)
    assert (report.fifo_priority, report.cpu, report.memory_locked) == (None, None, False)
    assert gc.isenabled() and gc.get_freeze_count() == 0  # released


def test_memory_is_not_locked_under_a_finite_limit_without_the_capability(
        refused: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    # MCL_FUTURE under a 64 MiB limit would turn later growth into MemoryError: refused
    # before mlockall is tried.
    monkeypatch.setattr(rt.resource, "getrlimit", lambda which: (64 << 20, 64 << 20))
    monkeypatch.setattr(rt, "_effective_capabilities", lambda: 0)
    report = _apply_and_release(RealtimeConfig(lock_memory=True))
    assert "mlockall" not in refused
    assert [w for w in report.warnings if w.startswith("memory not locked")] == [
        "memory not locked (RLIMIT_MEMLOCK is 65536 KiB without CAP_IPC_LOCK): page faults may "
        "delay cycles; grant CAP_IPC_LOCK or LimitMEMLOCK=infinity, or set "
        "runtime.realtime.lock_memory: false"]


def test_the_capability_or_an_unlimited_memlock_allows_locking(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rt.resource, "getrlimit", lambda which: (64 << 20, 64 << 20))
    monkeypatch.setattr(rt, "_effective_capabilities", lambda: 1 << rt.CAP_IPC_LOCK)
    assert rt._memlock_refusal() is None
    monkeypatch.setattr(rt, "_effective_capabilities", lambda: 0)
    monkeypatch.setattr(rt.resource, "getrlimit",
                        lambda which: (rt.resource.RLIM_INFINITY, rt.resource.RLIM_INFINITY))
    assert rt._memlock_refusal() is None


def test_settings_not_asked_for_are_not_touched(refused: list[str]) -> None:
    report = _apply_and_release(RealtimeConfig(cpu=None, lock_memory=False))
    assert refused == ["sched_setscheduler"]
    assert len(report.warnings) == 1


def test_disabled_does_nothing(refused: list[str]) -> None:
    report = rt.apply(RealtimeConfig(enabled=False))
    assert refused == [] and report.warnings == () and report.applied == ()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert rt.release(report) == ()


def test_effective_capabilities_reads_this_process() -> None:
    with open("/proc/self/status", encoding="ascii") as status:
        line = next(x for x in status if x.startswith("CapEff:"))
    assert rt._effective_capabilities() == int(line.split()[1], 16)
