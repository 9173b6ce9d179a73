"""Links and other users' files in the runtime, state and logs folders are never followed or
written, root included (the tests run as whoever runs them; the ownership cases chown, which
needs root, and are skipped otherwise)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gpcd.runtime import faultlatch, safefile
from gpcd.runtime.paths import FAULT_FILE, PID_FILE, RUNNING_FILE
from gpcd.runtime.pidfile import AlreadyRunning, PidFile, read_pid
from gpcd.runtime.telemetry import CsvWriter, TelemetryRing

GPCD = [sys.executable, "-m", "gpcd"]
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="chown to another uid needs root")
OTHER_UID = 65534


@pytest.fixture
def victim(tmp_path: Path) -> Path:
    """A file a link points at: it must come out of every test unchanged."""
    v = tmp_path / "victim"
    v.write_text('{"reason": "secret of another file"}')
    return v


def unchanged(v: Path) -> bool:
    return v.read_text() == '{"reason": "secret of another file"}'


def test_a_pid_file_link_is_refused(tmp_path: Path, victim: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / PID_FILE).symlink_to(victim)
    with pytest.raises(AlreadyRunning, match="symbolic link"):
        PidFile(run / PID_FILE).acquire()
    assert unchanged(victim)
    assert read_pid(run / PID_FILE) is None


@needs_root
def test_another_users_runtime_folder_or_pid_file_is_refused_for_root_too(
        tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    os.chown(run, OTHER_UID, OTHER_UID)
    with pytest.raises(AlreadyRunning, match=f"uid {OTHER_UID}"):
        PidFile(run / PID_FILE).acquire()
    os.chown(run, os.geteuid(), os.getegid())
    (run / PID_FILE).write_text("1\n")
    os.chown(run / PID_FILE, OTHER_UID, OTHER_UID)
    with pytest.raises(AlreadyRunning, match=f"uid {OTHER_UID}"):
        PidFile(run / PID_FILE).acquire()


def test_the_running_marker_replaces_a_link_and_counts_it_as_left_behind(
        tmp_path: Path, victim: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    (state / RUNNING_FILE).symlink_to(victim)
    assert faultlatch.mark_running(state) is True
    assert unchanged(victim)
    assert not (state / RUNNING_FILE).is_symlink()
    assert (state / RUNNING_FILE).read_text() == f"{os.getpid()}\n"


def test_a_dangling_marker_link_is_not_created_through(tmp_path: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    (state / RUNNING_FILE).symlink_to(tmp_path / "created")
    faultlatch.mark_running(state)
    assert not (tmp_path / "created").exists()


def test_the_latch_temp_file_link_is_not_written_through(tmp_path: Path, victim: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    (state / "fault.tmp").symlink_to(victim)
    faultlatch.persist(state, "tilt")
    assert unchanged(victim)
    assert faultlatch.load(state) == "tilt"


def test_a_latch_link_is_a_latch_and_leaks_nothing(tmp_path: Path, victim: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    (state / FAULT_FILE).symlink_to(victim)
    reason = faultlatch.load(state) or ""
    assert reason.startswith("unreadable fault latch") and "secret" not in reason


@needs_root
def test_another_users_latch_is_a_latch_and_leaks_nothing(tmp_path: Path) -> None:
    state = tmp_path / "state"
    faultlatch.persist(state, "secret")
    os.chown(state / FAULT_FILE, OTHER_UID, OTHER_UID)
    assert (faultlatch.load(state) or "").startswith("unreadable fault latch")


@pytest.mark.parametrize("keep", [0, 2])
def test_a_dangling_telemetry_link_is_not_created_through(tmp_path: Path, keep: int) -> None:
    path = tmp_path / "t.csv"
    path.symlink_to(tmp_path / "elsewhere.csv")
    w = CsvWriter(path, TelemetryRing(8, with_truth=False), keep=keep, guarded=True)
    w.close()
    assert not (tmp_path / "elsewhere.csv").exists()
    assert not path.is_symlink() and path.read_text().startswith("cycle,")


def test_a_telemetry_link_with_keep_0_is_not_truncated(tmp_path: Path, victim: Path) -> None:
    path = tmp_path / "t.csv"
    path.symlink_to(victim)
    CsvWriter(path, TelemetryRing(8, with_truth=False), keep=0, guarded=True).close()
    assert unchanged(victim)


def test_a_telemetry_hard_link_with_keep_0_is_not_truncated(tmp_path: Path,
                                                             victim: Path) -> None:
    path = tmp_path / "t.csv"
    os.link(victim, path)
    CsvWriter(path, TelemetryRing(8, with_truth=False), keep=0, guarded=True).close()
    assert unchanged(victim)


def test_rotation_over_a_linked_generation_renames_the_link_only(tmp_path: Path,
                                                                 victim: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("cycle\n1\n")
    path.with_name("t.csv.1").symlink_to(victim)
    CsvWriter(path, TelemetryRing(8, with_truth=False), keep=3, guarded=True).close()
    assert unchanged(victim) and path.with_name("t.csv.2").is_symlink()


def test_open_existing_refuses_a_folder_and_a_link(tmp_path: Path, victim: Path) -> None:
    (tmp_path / "link").symlink_to(victim)
    with pytest.raises(OSError, match="symbolic link"):
        safefile.open_existing(tmp_path / "link")
    with pytest.raises(OSError):
        safefile.open_existing(tmp_path)


def test_start_detach_refuses_a_linked_log(
        tmp_path: Path, victim: Path) -> None:
    """The detached log, linked to another file: refused in one line, the file untouched."""
    cfg = tmp_path / "gpcd.yaml"
    cfg.write_text(yaml.safe_dump({
        "runtime": {"runtime_dir": str(tmp_path / "run"), "state_dir": str(tmp_path / "state"),
                    "realtime": {"enabled": False}},
        "sim": {"initial_tilt_deg": 0.0}}))
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "gpcd.log").symlink_to(victim)
    try:
        r = subprocess.run([*GPCD, "start", "--config", str(cfg), "--detach"],
                           capture_output=True, text=True, timeout=20)
    finally:  # a daemon that detached after all must not outlive the test
        subprocess.run([*GPCD, "stop", "--runtime-dir", str(tmp_path / "run")],
                       capture_output=True, timeout=20)
    assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr
    assert "symbolic link" in r.stderr and "gpcd.log" in r.stderr
    assert unchanged(victim)
    assert json.loads(victim.read_text())["reason"] == "secret of another file"


@needs_root
def test_start_refuses_another_users_state_folder_as_root(tmp_path: Path) -> None:
    cfg = tmp_path / "gpcd.yaml"
    cfg.write_text(yaml.safe_dump({
        "runtime": {"runtime_dir": str(tmp_path / "run"), "state_dir": str(tmp_path / "state"),
                    "realtime": {"enabled": False}},
        "sim": {"initial_tilt_deg": 0.0}}))
    (tmp_path / "state").mkdir()
    os.chown(tmp_path / "state", OTHER_UID, OTHER_UID)
    r = subprocess.run([*GPCD, "start", "--config", str(cfg), "--duration", "0.2"],
                       capture_output=True, text=True, timeout=20)
    assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr
    assert f"uid {OTHER_UID}" in r.stderr and "state" in r.stderr
    assert not (tmp_path / "state" / RUNNING_FILE).exists()


def test_the_daemons_telemetry_is_guarded_a_users_output_is_not(tmp_path: Path,
                                                                 victim: Path) -> None:
    """The daemon's telemetry link (keep: 0) is replaced, the file it pointed at untouched;
    an unguarded writer (``simulate --out`` to a link such as /dev/stdout) writes through."""
    from gpcd.config import from_mapping
    from gpcd.runtime import daemon, logs

    link = tmp_path / "telemetry.csv"
    link.symlink_to(victim)
    cfg = from_mapping({
        "runtime": {"runtime_dir": str(tmp_path / "run"), "state_dir": str(tmp_path / "state"),
                    "realtime": {"enabled": False},
                    "telemetry": {"path": str(link), "keep": 0}},
        "sim": {"initial_tilt_deg": 0.0}}, "<test>")
    logs.configure(open(os.devnull, "w"), json_lines=True)  # noqa: SIM115
    assert daemon.run(cfg, daemon.Options(duration_s=0.2)) == 0
    assert unchanged(victim) and not link.is_symlink()
    assert link.read_text().startswith("cycle,")
    out = tmp_path / "out.csv"
    out.symlink_to(tmp_path / "target.csv")
    CsvWriter(out, TelemetryRing(8, with_truth=False)).close()
    assert (tmp_path / "target.csv").read_text().startswith("cycle,")
