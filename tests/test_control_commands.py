"""The control commands as an operator and a script use them: exit statuses, ``--json``,
``--runtime-dir``, "permission denied", ``zero`` beside a running daemon, a bad request to a
live daemon, and what the human ``status`` shows."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from gpcd.cli import main as cli_main
from gpcd.commands.control import print_status
from gpcd.runtime import faultlatch
from gpcd.runtime.control_socket import ControlError, ControlServer, request

GPCD = [sys.executable, "-m", "gpcd"]


def write_config(tmp: Path, **sections: Any) -> Path:
    data: dict[str, Any] = {
        "runtime": {"runtime_dir": str(tmp / "run"), "state_dir": str(tmp / "state"),
                    "telemetry": {"path": str(tmp / "telemetry.csv")}},
        "sim": {"initial_tilt_deg": 0.0},
    }
    for key, value in sections.items():
        data.setdefault(key, {}).update(value)
    path = tmp / "gpcd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def gpcd(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GPCD, *map(str, args)], capture_output=True, text=True, timeout=30)


@pytest.fixture
def daemon() -> Iterator[Callable[[Path], subprocess.Popen[str]]]:
    procs: list[subprocess.Popen[str]] = []

    def start(config: Path) -> subprocess.Popen[str]:
        proc = subprocess.Popen([*GPCD, "start", "--config", str(config)], text=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs.append(proc)
        sock = config.parent / "run" / "control.sock"
        deadline = time.monotonic() + 20
        while True:
            try:
                if request(sock, "status", timeout_s=1.0)["ok"]:
                    return proc
            except (ControlError, TimeoutError):
                pass
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the daemon never answered"
            time.sleep(0.02)

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_exit_statuses_without_a_daemon(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    r = gpcd("status", "--config", cfg)
    assert r.returncode == 1 and "no gpcd daemon" in r.stderr and r.stderr.count("\n") == 1
    r = gpcd("status", "--json", "--config", cfg)
    assert r.returncode == 1 and json.loads(r.stdout) == {"state": "not running"}
    r = gpcd("stop", "--config", cfg)  # as systemctl stop: nothing to stop is success
    assert r.returncode == 0 and "not running" in r.stdout, r.stderr
    r = gpcd("stop", "--json", "--config", cfg)
    assert r.returncode == 0 and json.loads(r.stdout) == {"state": "not running"}
    r = gpcd("arm", "--config", cfg)  # arming needs a daemon
    assert r.returncode == 1 and "no gpcd daemon" in r.stderr
    r = gpcd("reset", "--json", "--config", cfg)  # nothing latched: idempotent
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"state": "not running", "changed": False,
                                    "state_dir": str(tmp_path / "state")}


def test_arm_reset_and_stop_are_idempotent_and_say_what_happened(tmp_path: Path,
                                                                  daemon: Any) -> None:
    cfg = write_config(tmp_path, safety={"arming": "manual"})
    proc = daemon(cfg)
    r = gpcd("reset", "--config", cfg)
    assert r.returncode == 0 and "nothing to reset: disarmed" in r.stdout, r.stderr
    r = gpcd("arm", "--json", "--config", cfg)
    assert r.returncode == 0 and json.loads(r.stdout) == {"state": "idle", "changed": True}
    r = gpcd("arm", "--config", cfg)
    assert r.returncode == 0 and "already armed" in r.stdout, r.stderr
    r = gpcd("status", "--config", cfg)
    assert r.returncode == 0
    # the commissioning step watches the commanded torque's sign; work time and telemetry too
    for label in ("torque ", "N*m commanded", "work ", "telemetry "):
        assert label in r.stdout, r.stdout
    r = gpcd("stop", "--json", "--config", cfg)
    assert r.returncode == 0, r.stderr
    said = json.loads(r.stdout)
    assert said["state"] == "stopping" and said["previous"] in ("idle", "running")
    assert said["pid"] == proc.pid and said["fault_reason"] is None
    assert proc.wait(timeout=5) == 0


def test_status_is_3_in_a_fault_and_stop_says_it_ended_there(tmp_path: Path,
                                                             daemon: Any) -> None:
    cfg = write_config(tmp_path)
    faultlatch.persist(tmp_path / "state", "wheel over speed")
    proc = daemon(cfg)
    r = gpcd("status", "--config", cfg)
    assert r.returncode == 3 and "fault" in r.stdout and "wheel over speed" in r.stdout
    r = gpcd("status", "--json", "--config", cfg)
    assert r.returncode == 3 and json.loads(r.stdout)["state"] == "fault"
    r = gpcd("arm", "--config", cfg)
    assert r.returncode == 1 and "reset first" in r.stderr
    r = gpcd("stop", "--config", cfg)
    assert r.returncode == 0, r.stderr
    assert "stopped in fault" in r.stdout and "wheel over speed" in r.stdout
    assert proc.wait(timeout=5) == 3


def test_runtime_dir_stops_a_daemon_whose_config_has_since_broken(tmp_path: Path,
                                                                  daemon: Any) -> None:
    cfg = write_config(tmp_path)
    proc = daemon(cfg)
    cfg.write_text("controller: {horizon: 0}\n")  # edited into an error while it runs
    assert gpcd("status", "--config", cfg).returncode == 2
    run = tmp_path / "run"
    r = gpcd("status", "--json", "--runtime-dir", run)
    assert r.returncode == 0 and json.loads(r.stdout)["pid"] == proc.pid, r.stderr
    r = gpcd("stop", "--runtime-dir", run, "--config", cfg)
    assert r.returncode == 2 and "exclude each other" in r.stderr
    r = gpcd("stop", "--runtime-dir", run)
    assert r.returncode == 0 and f"pid {proc.pid}" in r.stdout, r.stderr
    assert proc.wait(timeout=5) == 0
    r = gpcd("reset", "--runtime-dir", run)  # no daemon, and no config to find the latch
    assert r.returncode == 1 and "--config" in r.stderr


def test_zero_refuses_beside_a_running_daemon_and_acts_after_a_kill(tmp_path: Path,
                                                                    daemon: Any) -> None:
    cfg = write_config(tmp_path)
    proc = daemon(cfg)
    r = gpcd("zero", "--config", cfg)
    assert r.returncode == 1 and f"pid {proc.pid}" in r.stderr and "--force" in r.stderr
    assert r.stderr.count("\n") == 1 and "at zero" not in r.stdout
    r = gpcd("zero", "--force", "--json", "--config", cfg)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"motor": "sim", "zeroed": True, "forced": True}
    # SIGKILL: the pid file and the running marker stay behind, nobody holds the lock, and
    # systemd's ExecStopPost zero must act
    proc.kill()
    proc.wait(timeout=5)
    assert (tmp_path / "run" / "gpcd.pid").exists()
    assert (tmp_path / "state" / "running").exists()
    r = gpcd("zero", "--json", "--config", cfg)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"motor": "sim", "zeroed": True, "forced": False}


def test_a_3000_deep_request_to_the_daemon_is_answered_and_no_fault(tmp_path: Path,
                                                                     daemon: Any) -> None:
    cfg = write_config(tmp_path)
    proc = daemon(cfg)
    sock = tmp_path / "run" / "control.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(3)
        s.connect(str(sock))
        s.sendall(b'{"cmd": "status", "x": ' + b"[" * 3000 + b"\n")
        answer = json.loads(s.recv(4096))
    assert answer["ok"] is False and "nested too deep" in answer["error"]
    time.sleep(0.1)
    status = request(sock, "status")
    assert status["state"] == "running" and status["fault_reason"] is None
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5) == 0


def _status_answer(**extra: Any) -> dict[str, Any]:
    motor = {"kind": "can-motor", "writes": 10, "bad_bytes": 0, "warning": None}
    answer: dict[str, Any] = {
        "state": "running", "fault_reason": None, "cycles": 10, "overruns": 0,
        "wake_latency_us": {"p50": 10.0, "p99": 40.0, "max": 90.0},
        "work_us": {"p50": 60.0, "p99": 80.0, "max": 120.0},
        "theta1_deg": 0.5, "torque_nm": -0.0123, "uptime_s": 0.1, "period_s": 0.01,
        "telemetry": {"path": "/tmp/t.csv", "rows": 10, "lost": 0},
        "drivers": {"motor": motor}}
    answer.update(extra)
    return answer


def test_human_status_shows_torque_dry_run_work_and_warnings(
        capsys: pytest.CaptureFixture[str]) -> None:
    print_status(_status_answer())
    out = capsys.readouterr().out
    assert "torque       -0.0123 N*m commanded" in out
    assert "work         p50 60.0, p99 80.0, max 120.0 us" in out
    assert "telemetry    /tmp/t.csv: rows 10, lost 0" in out
    assert "dry run" not in out and "warning" not in out  # absent, or null: not printed
    answer = _status_answer(dry_run=True, telemetry=None)
    answer["drivers"]["motor"]["warning"] = "CAN error-passive"
    print_status(answer)
    out = capsys.readouterr().out
    assert "dry run      yes" in out and "warning: CAN error-passive" in out
    assert "telemetry    none" in out
    assert "qp fallbacks" not in out  # null: not cgpc
    print_status(_status_answer(qp_fallbacks=3))
    assert "qp fallbacks 3 cycles" in capsys.readouterr().out


def _as_nobody(args: list[str]) -> tuple[int, str]:
    """``gpcd ARGS`` run in a child that became uid/gid 65534: (exit status, stderr)."""
    with tempfile.TemporaryFile("w+") as err:
        pid = os.fork()
        if pid == 0:
            status = 99
            try:
                sys.stderr = os.fdopen(os.dup(err.fileno()), "w")  # not pytest's capture
                sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - flushed before _exit
                os.setgroups([])
                os.setgid(65534)
                os.setuid(65534)
                status = cli_main(args)
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(status)
        _, raw = os.waitpid(pid, 0)
        err.seek(0)
        return os.waitstatus_to_exitcode(raw), err.read()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user")
def test_a_refused_operator_is_told_permission_denied() -> None:
    """A socket anyone may open (0666 in a 0755 folder): the daemon's credential check
    refuses uid 65534. Every command says "permission denied", in one line, exit 1."""
    folder = Path(tempfile.mkdtemp(prefix="gpcd-deny-"))
    os.chmod(folder, 0o755)
    server = ControlServer(folder / "control.sock",
                           lambda req: {"ok": True, **_status_answer(), "pid": 1})
    os.chmod(server.path, 0o666)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            server.serve_once(time.monotonic_ns())
            time.sleep(0.001)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    commands = (["status"], ["status", "--json"], ["stop"], ["reset"], ["arm"])
    try:
        for args in commands:
            # as root first: allowed, and every module the child needs is imported (the child
            # cannot read the interpreter's library as uid 65534)
            assert cli_main([*args, "--runtime-dir", str(folder)]) == 0, args
        for args in commands:
            status, err = _as_nobody([*args, "--runtime-dir", str(folder)])
            assert status == 1, (args, err)
            assert err.count("\n") == 1 and "permission denied" in err, (args, err)
            assert "Traceback" not in err and "pid None" not in err and "no daemon" not in err
        assert server.refused == 5
        # a socket its mode refuses (0660 root:root) says the same, and reset touches no disk
        os.chmod(server.path, 0o660)
        status, err = _as_nobody(["reset", "--runtime-dir", str(folder)])
        assert status == 1 and "permission denied" in err and "no daemon" not in err, err
    finally:
        stop.set()
        thread.join()
        server.close()
        shutil.rmtree(folder)


def test_stop_reports_a_fault_latched_on_the_way_out(tmp_path: Path, cli: Any,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Running when asked, but the exit path latched (a last zero that failed: exit 3): stop
    reads the latch the daemon left in its state directory and says it ended in fault."""
    from gpcd.commands import control as commands

    cfg = write_config(tmp_path)
    answers = {"ok": True, "pid": 4242, "state": "running", "fault_reason": None}
    monkeypatch.setattr(commands, "request", lambda path, cmd: dict(answers))
    monkeypatch.setattr(commands, "holder", lambda path: None)
    r = cli(["stop", "--config", cfg])
    assert r.status == 0 and "stopped safely from running" in r.out
    faultlatch.persist(tmp_path / "state", "motor not zeroed at stop: EIO")
    r = cli(["stop", "--json", "--config", cfg])
    assert r.status == 0
    assert json.loads(r.out) == {"pid": 4242, "state": "fault", "previous": "running",
                                 "fault_reason": "motor not zeroed at stop: EIO"}


def test_idle_connections_do_not_lock_an_operator_out_of_a_daemon(tmp_path: Path,
                                                                  daemon: Any) -> None:
    cfg = write_config(tmp_path)
    proc = daemon(cfg)
    sock = tmp_path / "run" / "control.sock"
    idle = []
    for _ in range(20):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(1)
        s.connect(str(sock))
        idle.append(s)
    try:
        time.sleep(0.05)
        t0 = time.monotonic()
        assert request(sock, "status")["state"] == "running"
        assert time.monotonic() - t0 < 0.3  # one slice or two at 100 Hz; it was ~1 s
        r = gpcd("stop", "--config", cfg)
        assert r.returncode == 0 and "stopped safely" in r.stdout, r.stderr
        assert proc.wait(timeout=5) == 0
    finally:
        for s in idle:
            s.close()
