"""The daemon as a process: start / status / stop / arm / reset / zero, signals, a second start,
a stale pid file, the fault latch across restarts, systemd notifications on a fake socket."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from gpcd.cli import main as cli_main
from gpcd.runtime import faultlatch
from gpcd.runtime.control_socket import NoDaemon, request

GPCD = [sys.executable, "-m", "gpcd"]


def write_config(tmp: Path, **sections: Any) -> Path:
    data: dict[str, Any] = {
        "runtime": {"runtime_dir": str(tmp / "run"), "state_dir": str(tmp / "state"),
                    "telemetry": {"path": str(tmp / "telemetry.csv")}},
        "sim": {"initial_tilt_deg": 10.0},
    }
    for key, value in sections.items():
        data.setdefault(key, {}).update(value)
    path = tmp / "gpcd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def gpcd(*args: str, timeout: float = 20.0, env: dict[str, str] | None = None
         ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GPCD, *args], capture_output=True, text=True, timeout=timeout,
                          env=env)


def answers(sock: Path) -> bool:
    try:
        return bool(request(sock, "status", timeout_s=1.0)["ok"])
    except (NoDaemon, TimeoutError):
        return False


def wait_for_socket(tmp: Path, proc: subprocess.Popen[str], timeout: float = 15.0) -> None:
    """Until the daemon answers (a socket file left by a killed one does not count)."""
    sock = tmp / "run" / "control.sock"
    deadline = time.monotonic() + timeout
    while not answers(sock):
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            raise AssertionError(f"daemon exited {proc.returncode}: {err}")
        if time.monotonic() > deadline:
            raise AssertionError("daemon socket never appeared")
        time.sleep(0.02)


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Any]:
    procs: list[subprocess.Popen[str]] = []

    def start(config: Path, *extra: str, env: dict[str, str] | None = None
              ) -> subprocess.Popen[str]:
        proc = subprocess.Popen([*GPCD, "start", "--config", str(config), *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
        procs.append(proc)
        wait_for_socket(config.parent, proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def telemetry(tmp: Path) -> tuple[list[str], list[list[str]]]:
    lines = (tmp / "telemetry.csv").read_text().splitlines()
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


def test_start_status_stop_balances_and_logs_every_cycle(tmp_path: Path, daemon: Any) -> None:
    cfg = write_config(tmp_path)
    proc = daemon(cfg)
    time.sleep(2.5)
    st = gpcd("status", "--json", "--config", str(cfg))
    assert st.returncode == 0, st.stderr
    status = json.loads(st.stdout)
    assert status["state"] == "running" and status["fault_reason"] is None
    assert status["cycles"] > 150 and abs(status["theta1_deg"]) < 0.5
    assert set(status["wake_latency_us"]) == {"p50", "p99", "max"}
    readable = gpcd("status", "--config", str(cfg))
    assert readable.returncode == 0 and "running" in readable.stdout
    # in this process, so the figure is the stop itself, not a Python interpreter's start-up
    t0 = time.monotonic()
    assert cli_main(["stop", "--config", str(cfg)]) == 0
    elapsed = time.monotonic() - t0
    assert proc.wait(timeout=5) == 0
    assert elapsed < 1.0, f"gpcd stop took {elapsed:.2f} s"
    header, rows = telemetry(tmp_path)
    col = {name: i for i, name in enumerate(header)}
    assert [int(r[0]) for r in rows] == list(range(len(rows)))
    assert rows[-1][col["state"]] == "stopping"
    assert float(rows[-1][col["u"]]) == 0.0 and float(rows[-1][col["voltage"]]) == 0.0
    late = [abs(float(r[col["theta1_true"]])) for r in rows if float(r[col["t"]]) >= 2.0]
    assert late and max(late) < 0.5 * 3.14159 / 180
    assert not (tmp_path / "run" / "gpcd.pid").exists()
    assert not (tmp_path / "run" / "control.sock").exists()
    # the log went to stdout as JSON lines (stdout is a pipe, not a TTY)
    events = [json.loads(line)["event"] for line in proc.stdout.read().splitlines()]  # type: ignore[union-attr]
    assert "running" in events and "stopped" in events


def test_sigterm_is_a_safe_stop_and_a_second_start_is_refused(tmp_path: Path,
                                                               daemon: Any) -> None:
    cfg = write_config(tmp_path, sim={"initial_tilt_deg": 0.0})  # a dry run drives nothing
    proc = daemon(cfg, "--dry-run")
    second = gpcd("start", "--config", str(cfg), "--duration", "1")
    assert second.returncode == 1
    assert second.stderr.count("\n") == 1 and "another gpcd" in second.stderr
    status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
    assert status["drivers"]["motor"]["kind"] == "none"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5) == 0
    header, rows = telemetry(tmp_path)
    assert rows[-1][header.index("state")] == "stopping"


def test_no_daemon_status_and_stop_say_so_in_one_line(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    for cmd in ("status", "arm"):  # stop with no daemon is 0: tests/test_control_commands.py
        r = gpcd(cmd, "--config", str(cfg))
        assert r.returncode == 1, cmd
        assert r.stderr.count("\n") == 1 and "no gpcd daemon" in r.stderr, r.stderr


def test_a_stale_pid_file_is_taken_over(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "gpcd.pid").write_text("999999\n")
    r = gpcd("start", "--config", str(cfg), "--duration", "0.3")
    assert r.returncode == 0, r.stderr


def test_a_fault_survives_a_restart_until_reset(tmp_path: Path, daemon: Any) -> None:
    # engaged at 10°, a 10 mV motor cannot hold it: a tilt fault while running
    faulting = write_config(tmp_path, safety={"engage_tilt_deg": 11, "max_tilt_deg": 12},
                            motor={"voltage_limit": 0.01})
    r = gpcd("start", "--config", str(faulting), "--duration", "1.5")
    assert r.returncode == 3, r.stderr
    assert "tilt" in (faultlatch.load(tmp_path / "state") or "")
    # upright exactly: the unpowered sim pendulum stays there while the fault holds the torque at 0
    cfg = write_config(tmp_path, sim={"initial_tilt_deg": 0.0})
    proc = daemon(cfg)
    status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
    assert status["state"] == "fault" and "earlier run" in status["fault_reason"]
    assert gpcd("arm", "--config", str(cfg)).returncode == 1
    reset = gpcd("reset", "--config", str(cfg))
    assert reset.returncode == 0, reset.stderr
    assert json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)["state"] == "disarmed"
    assert gpcd("arm", "--config", str(cfg)).returncode == 0
    time.sleep(0.2)
    assert json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)["state"] == "running"
    assert gpcd("stop", "--config", str(cfg)).returncode == 0
    assert proc.wait(timeout=5) == 0
    assert faultlatch.load(tmp_path / "state") is None


def test_reset_without_a_daemon_clears_the_latch(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    faultlatch.persist(tmp_path / "state", "wheel speed")
    assert gpcd("reset", "--config", str(cfg)).returncode == 0
    assert faultlatch.load(tmp_path / "state") is None
    assert gpcd("reset", "--config", str(cfg)).returncode == 0  # nothing latched: idempotent


def test_manual_arming_keeps_the_motor_at_zero_until_arm(tmp_path: Path, daemon: Any) -> None:
    # upright exactly, so the unpowered sim pendulum waits for the arm without falling
    cfg = write_config(tmp_path, safety={"arming": "manual"}, sim={"initial_tilt_deg": 0.0})
    proc = daemon(cfg)
    time.sleep(0.3)
    status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
    assert status["state"] == "disarmed" and status["torque_nm"] == 0.0
    assert gpcd("arm", "--config", str(cfg)).returncode == 0
    time.sleep(0.2)
    status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
    assert status["state"] == "running"
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=5) == 0


def test_systemd_notifications_on_a_fake_socket(tmp_path: Path) -> None:
    addr = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(addr)
    sock.settimeout(10)
    cfg = write_config(tmp_path)
    env = {**os.environ, "NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000"}
    proc = subprocess.Popen([*GPCD, "start", "--config", str(cfg), "--duration", "1.5"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    messages: list[tuple[float, str]] = []
    try:
        while True:
            data = sock.recv(4096).decode()
            messages.append((time.monotonic(), data))
            if "STOPPING=1" in data:
                break
    finally:
        sock.close()
    assert proc.wait(timeout=10) == 0
    kinds = [m for _, m in messages]
    assert kinds[0].startswith("READY=1")
    pings = [t for t, m in messages if m == "WATCHDOG=1"]
    assert len(pings) >= 8  # every 100 ms over ~1.5 s
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(0.1, abs=0.05)
    assert kinds.index("STOPPING=1") > kinds.index(next(m for m in kinds if m == "WATCHDOG=1"))


def test_detach_returns_once_running(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    r = gpcd("start", "--config", str(cfg), "--detach", timeout=20)
    assert r.returncode == 0, r.stderr
    assert "started" in r.stdout
    try:
        status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
        assert status["state"] == "running"
    finally:
        assert gpcd("stop", "--config", str(cfg)).returncode == 0
    assert not (tmp_path / "run" / "gpcd.pid").exists()
    events = [json.loads(line)["event"]
              for line in (tmp_path / "run" / "gpcd.log").read_text().splitlines()]
    assert events[0] == "starting" and events[-1] == "stopped"


def test_zero_writes_the_motor_without_a_daemon(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    r = gpcd("zero", "--config", str(cfg))
    assert r.returncode == 0 and "at zero" in r.stdout


def test_a_motor_that_cannot_be_zeroed_stops_the_start(tmp_path: Path) -> None:
    dac = tmp_path / "iio"
    dac.mkdir()
    (dac / "out_voltage0_scale").write_text("0.8\n")
    (dac / "out_voltage0_raw").symlink_to("/dev/full")  # opens; every write fails
    cfg = write_config(tmp_path, drivers={
        "inclinometer": {"kind": "sim"}, "encoder": {"kind": "sim"},
        "motor": {"kind": "iio-dac", "path": str(dac / "out_voltage0_raw"),
                  "raw_range": [0, 4095], "zero_raw": 2048},
        "allow_mixed": True})
    r = gpcd("start", "--config", str(cfg), "--duration", "1")
    assert r.returncode == 1, r.stderr
    assert "cannot be zeroed" in r.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "run" / "gpcd.pid").exists()


def test_bad_config_is_exit_2_in_one_line(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, controller={"horizon": 0})
    r = gpcd("start", "--config", str(cfg))
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "controller.horizon" in r.stderr
    unstable = write_config(tmp_path, controller={"period_s": 0.001, "horizon": 40})
    r = gpcd("start", "--config", str(unstable))
    assert r.returncode == 2 and "horizon 40" in r.stderr
    detached = gpcd("start", "--config", str(unstable), "--detach")
    assert detached.returncode == 2 and detached.stderr.count("\n") == 1


def test_zero_fails_loudly_when_the_write_fails(tmp_path: Path) -> None:
    """An IIO DAC whose raw file cannot be written: exit 1, one line, never "at zero"."""
    dac = tmp_path / "iio"
    dac.mkdir()
    (dac / "out_voltage0_raw").write_text("2048\n")
    (dac / "out_voltage0_scale").write_text("0.8\n")
    cfg = write_config(tmp_path, drivers={
        "inclinometer": {"kind": "sim"}, "encoder": {"kind": "sim"},
        "motor": {"kind": "iio-dac", "path": str(dac / "out_voltage0_raw"),
                  "raw_range": [0, 4095], "zero_raw": 2048},
        "allow_mixed": True})
    ok = gpcd("zero", "--config", str(cfg))
    assert ok.returncode == 0, ok.stderr
    assert "at zero" in ok.stdout
    # opens fine, every write fails (ENOSPC): the driver records it, zero must not claim success
    (dac / "out_voltage0_raw").unlink()
    (dac / "out_voltage0_raw").symlink_to("/dev/full")
    bad = gpcd("zero", "--config", str(cfg))
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1, bad.stderr
    assert "at zero" not in bad.stdout


def test_a_killed_daemon_leaves_a_fault_for_the_next_start(tmp_path: Path, daemon: Any) -> None:
    """SIGKILL runs no exit path: the marker it leaves is latched at the next start, so a
    watchdog restart of an auto-armed daemon does not re-engage with nobody there."""
    cfg = write_config(tmp_path, sim={"initial_tilt_deg": 0.0})
    proc = daemon(cfg)
    proc.kill()
    proc.wait(timeout=5)
    proc = daemon(cfg)
    status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
    assert status["state"] == "fault" and "without a safe stop" in status["fault_reason"]
    assert gpcd("reset", "--config", str(cfg)).returncode == 0
    assert gpcd("stop", "--config", str(cfg)).returncode == 0
    assert proc.wait(timeout=5) == 0
    # a clean stop leaves neither the marker nor a latch: the next start is not faulted
    proc = daemon(cfg)
    status = json.loads(gpcd("status", "--json", "--config", str(cfg)).stdout)
    assert status["state"] == "running"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=5) == 0


def test_a_detached_daemon_whose_parent_is_gone_says_ready_without_a_fault() -> None:
    """The parent of ``start --detach`` interrupted before the loop ran: the daemon's ready
    message finds a closed pipe (EPIPE), which is dropped instead of raising into the slack."""
    from gpcd.commands.start import _ParentPipe

    read_fd, write_fd = os.pipe()
    os.close(read_fd)
    pipe = _ParentPipe(write_fd)
    pipe.ready()  # raised BrokenPipeError before
    assert pipe.fd == -1
    pipe.say("a later error\n")  # the one message was sent (or dropped): nothing more
