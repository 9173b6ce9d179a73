"""systemd/gpcd.service: it verifies, scores ≤ 2.0 on ``systemd-analyze security``, carries the
directives the daemon relies on, and its sandbox (MemoryDenyWriteExecute=, ProcSubset=pid) lets
the daemon's code run. None of this needs systemd as PID 1: ``systemd-analyze`` works offline on a
copy of the unit, and the two sandbox features are reproduced with the kernel interfaces systemd
uses (PR_SET_MDWE; a procfs mounted ``subset=pid,hidepid=invisible``), as root.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parent.parent / "systemd"
UNIT = SYSTEMD / "gpcd.service"
INSTALLED_GPCD = "/usr/local/bin/gpcd"
MAX_EXPOSURE = 2.0


def directives(text: str) -> dict[str, list[tuple[str, str]]]:
    """A unit file as {section: [(key, value), ...]}, repeated keys kept in order."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], [])
            continue
        key, _, value = line.partition("=")
        current.append((key.strip(), value.strip()))
    return sections


def values(section: list[tuple[str, str]], key: str) -> list[str]:
    return [v for k, v in section if k == key]


@pytest.fixture(scope="module")
def service() -> list[tuple[str, str]]:
    return directives(UNIT.read_text())["Service"]


@pytest.fixture
def testable_unit(tmp_path: Path) -> Path:
    """A copy of the unit whose ExecStart/ExecStopPost name this environment's gpcd, so that
    ``systemd-analyze verify`` finds the binary."""
    gpcd = Path(sys.executable).with_name("gpcd")
    assert gpcd.is_file()
    text = UNIT.read_text()
    assert INSTALLED_GPCD in text
    copy = tmp_path / "gpcd.service"
    copy.write_text(text.replace(INSTALLED_GPCD, str(gpcd)))
    return copy


def analyze(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", *args], capture_output=True, text=True,
                          timeout=60)


def test_verify_reports_nothing(testable_unit: Path) -> None:
    run = analyze("verify", str(testable_unit))
    assert run.returncode == 0, run.stderr
    assert run.stdout + run.stderr == ""


def test_verify_would_report_a_mistake(testable_unit: Path) -> None:
    # The check above means something: a misspelt directive does not pass silently.
    testable_unit.write_text(testable_unit.read_text().replace("ProtectHome=", "ProtecHome="))
    run = analyze("verify", str(testable_unit))
    assert "ProtecHome" in run.stdout + run.stderr


def exposure(unit: Path) -> float:
    run = analyze("security", "--offline=true", "--no-pager", str(unit))
    match = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", run.stdout)
    assert match, run.stdout + run.stderr
    return float(match.group(1))


def test_security_exposure_is_at_most_2(testable_unit: Path) -> None:
    score = exposure(testable_unit)
    print(f"systemd-analyze security --offline=true: overall exposure {score}")
    assert score <= MAX_EXPOSURE


def test_the_score_is_earned_by_the_hardening(testable_unit: Path) -> None:
    text = testable_unit.read_text()
    bare = testable_unit.with_name("bare.service")
    bare.write_text("".join(line + "\n" for line in text.splitlines()
                            if not line.startswith(("Protect", "Restrict", "SystemCall",
                                                    "Private", "NoNewPrivileges"))))
    assert exposure(bare) > exposure(testable_unit) + 3.0


def test_type_notify_with_the_watchdog_and_the_main_process_only(
        service: list[tuple[str, str]]) -> None:
    assert values(service, "Type") == ["notify"]
    assert values(service, "NotifyAccess") == ["main"]
    assert len(values(service, "WatchdogSec")) == 1


def test_foreground_start_and_zero_after_every_stop(service: list[tuple[str, str]]) -> None:
    assert values(service, "ExecStart") == [f"{INSTALLED_GPCD} start --config /etc/gpcd/rig.yaml"]
    assert values(service, "ExecStopPost") == [
        f"{INSTALLED_GPCD} zero --config /etc/gpcd/rig.yaml"]


def test_a_safety_fault_is_not_restarted(service: list[tuple[str, str]]) -> None:
    assert values(service, "Restart") == ["on-failure"]
    assert values(service, "RestartPreventExitStatus") == ["3"]
    assert values(service, "KillSignal") == ["SIGTERM"]


def test_privileges_are_two_capabilities_and_the_rt_limits(
        service: list[tuple[str, str]]) -> None:
    assert values(service, "User") == ["gpcd"] and values(service, "Group") == ["gpcd"]
    wanted = {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert set(" ".join(values(service, "AmbientCapabilities")).split()) == wanted
    assert set(" ".join(values(service, "CapabilityBoundingSet")).split()) == wanted
    assert values(service, "LimitRTPRIO") == ["99"]
    assert values(service, "LimitMEMLOCK") == ["infinity"]
    assert values(service, "RestrictRealtime") == ["no"]


def test_no_process_wide_real_time_policy(service: list[tuple[str, str]]) -> None:
    # It would make every thread FIFO; gpcd.runtime.rt sets FIFO on the loop thread alone.
    keys = {k for k, _ in service}
    assert not keys & {"CPUSchedulingPolicy", "CPUSchedulingPriority", "CPUAffinity"}


def test_devices_stay_reachable(service: list[tuple[str, str]]) -> None:
    assert values(service, "PrivateDevices") in ([], ["no"])
    assert values(service, "DevicePolicy") == ["closed"]
    assert {"char-ttyUSB rw", "char-ttyACM rw", "char-ttyS rw"} <= set(
        values(service, "DeviceAllow"))
    assert "dialout" in values(service, "SupplementaryGroups")
    assert set(values(service, "RestrictAddressFamilies")[0].split()) == {"AF_UNIX", "AF_CAN"}
    assert values(service, "ReadWritePaths") == ["/sys/devices"]
    for key in ("RuntimeDirectory", "StateDirectory", "LogsDirectory"):
        assert values(service, key) == ["gpcd"]
    assert values(service, "RuntimeDirectoryMode") == ["0750"]


def test_sysusers_snippet_creates_the_service_user(tmp_path: Path) -> None:
    (tmp_path / "etc").mkdir()
    subprocess.run(["systemd-sysusers", f"--root={tmp_path}", str(SYSTEMD / "gpcd.sysusers")],
                   check=True, capture_output=True, timeout=30)
    passwd = (tmp_path / "etc/passwd").read_text().splitlines()
    group = (tmp_path / "etc/group").read_text().splitlines()
    user = next(line.split(":") for line in passwd if line.startswith("gpcd:"))
    gid = next(line.split(":")[2] for line in group if line.startswith("gpcd:"))
    assert user[3] == gid and user[5] == "/var/lib/gpcd" and user[6].endswith("nologin")


# What the daemon's process does under the sandbox: import everything (numpy, scipy, pyserial,
# python-can, ctypes), apply the real-time settings, compute a gain and run the controller.
_DAEMON_WORK = textwrap.dedent("""
    import json, mmap, os, sys
    from gpcd.runtime import rt, sdnotify
    from gpcd.cli import main
    from gpcd.config import RealtimeConfig
    import can, serial
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        wx = "allowed"
    except OSError:
        wx = "refused"
    cpu = max(os.sched_getaffinity(0))
    report = rt.apply(RealtimeConfig(priority=10, cpu=cpu, lock_memory=True))
    notifier = sdnotify.Notifier.from_environ({"NOTIFY_SOCKET": "@gpcd-test-nobody-listens"})
    notifier.ready()
    notifier.tick(0)
    notifier.close()
    rt.release(report)
    sys.stdout = open(os.devnull, "w")
    status = main(["simulate", "--duration", "0.5", "--json"])
    sys.stdout = sys.__stdout__
    print(json.dumps({"wx": wx, "status": status, "rt_warnings": list(report.warnings),
                      "cpuinfo": os.path.exists("/proc/cpuinfo")}))
""")

# PR_SET_MDWE with PR_MDWE_REFUSE_EXEC_GAIN (Linux ≥ 6.3), kept across execve like systemd's
# seccomp filter: no mapping both writable and executable, no mapping made executable later.
_UNDER_MDWE = textwrap.dedent("""
    import ctypes, os, sys
    if ctypes.CDLL(None, use_errno=True).prctl(65, 1, 0, 0, 0) != 0:
        sys.exit("PR_SET_MDWE: " + os.strerror(ctypes.get_errno()))
    os.execv(sys.executable, [sys.executable, "-c", sys.argv[1]])
""")


def run_daemon_work(prefix: list[str], mdwe: bool = True) -> dict[str, object]:
    sandbox = [sys.executable, "-c", _UNDER_MDWE] if mdwe else [sys.executable, "-c"]
    run = subprocess.run([*prefix, *sandbox, _DAEMON_WORK],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    result: dict[str, object] = json.loads(run.stdout.strip().splitlines()[-1])
    return result


def test_the_daemon_runs_under_memory_deny_write_execute() -> None:
    result = run_daemon_work([])
    assert result["wx"] == "refused"  # the sandbox is real
    assert result["status"] == 0 and result["rt_warnings"] == []


def test_the_daemon_runs_with_proc_subset_pid() -> None:
    unshare = shutil.which("unshare")
    assert unshare is not None
    mount_proc = "mount -t proc -o subset=pid,hidepid=invisible proc /proc && exec \"$@\""
    result = run_daemon_work([unshare, "--mount", "--pid", "--fork", "--propagation", "private",
                              "sh", "-c", mount_proc, "sh"])
    assert result["cpuinfo"] is False  # the sandbox is real: only /proc/<pid> is left
    assert result["wx"] == "refused" and result["status"] == 0


def expand_syscall_set(name: str) -> set[str]:
    """The system calls of a ``SystemCallFilter=`` item, groups expanded by systemd-analyze."""
    if not name.startswith("@"):
        return {name}
    run = analyze("syscall-filter", "--no-pager", name)
    assert run.returncode == 0, run.stderr
    names: set[str] = set()
    for line in run.stdout.splitlines()[1:]:
        item = line.strip()
        if item and not item.startswith("#"):
            names |= expand_syscall_set(item)
    return names


def test_every_system_call_of_the_daemon_passes_the_filter(
        service: list[tuple[str, str]], tmp_path: Path) -> None:
    allowed = {"execve", "exit", "exit_group", "getrlimit", "rt_sigreturn", "sigreturn"}
    # systemd.exec(5): the calls above are always allowed; the filter lines apply in order.
    for value in values(service, "SystemCallFilter"):
        deny = value.startswith("~")
        items = set().union(*(expand_syscall_set(i) for i in value.lstrip("~").split()))
        allowed = allowed - items if deny else allowed | items
    strace = shutil.which("strace")
    assert strace is not None
    trace = tmp_path / "trace"
    result = run_daemon_work([strace, "-f", "-qq", "-o", str(trace)], mdwe=False)
    assert result["status"] == 0 and result["rt_warnings"] == []
    used = set(re.findall(r"^\d+\s+([a-z0-9_]+)\(", trace.read_text(), re.MULTILINE))
    assert {"sched_setscheduler", "sched_setaffinity", "mlockall", "sendto"} <= used
    assert used - allowed == set()
