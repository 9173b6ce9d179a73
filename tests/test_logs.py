"""Event logging: a sink that fails never stops the daemon (counted, sent to stderr), syslog
priority prefixes under journald, the detached daemon's log rotated."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gpcd.runtime import faultlatch, logs
from gpcd.runtime.paths import RUNNING_FILE

GPCD = [sys.executable, "-m", "gpcd"]


def write_config(tmp: Path, **sections: object) -> Path:
    data: dict[str, object] = {
        "runtime": {"runtime_dir": str(tmp / "run"), "state_dir": str(tmp / "state"),
                    "realtime": {"enabled": False}},
        "sim": {"initial_tilt_deg": 1.0}, **sections}
    path = tmp / "gpcd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_broken_sink_is_counted_and_falls_back_to_stderr(
        capsys: pytest.CaptureFixture[str]) -> None:
    read_fd, write_fd = os.pipe()
    os.close(read_fd)
    stream = os.fdopen(write_fd, "w")
    logs.configure(stream, json_lines=True)
    before = logs.dropped()
    logs.get().error("fault", reason="tilt")  # EPIPE: must not raise
    logs.get().info("state", state="disarmed")
    assert logs.dropped() == before + 2
    err = capsys.readouterr().err.splitlines()
    assert [json.loads(line)["event"] for line in err] == ["fault", "state"]


def test_start_with_its_stdout_closed_balances_on_and_exits_0(tmp_path: Path) -> None:
    """``gpcd start | head -n1``: the log's broken pipe is no internal error, no fault, no lost
    marker; the run ends at its duration with status 0."""
    cfg = write_config(tmp_path)
    proc = subprocess.Popen([*GPCD, "start", "--config", str(cfg), "--duration", "1.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline()
    proc.stdout.close()
    _, err = proc.communicate(timeout=20)
    assert json.loads(first)["event"] == "starting"
    assert proc.returncode == 0, err
    assert "internal error" not in err
    assert faultlatch.load(tmp_path / "state") is None
    assert not (tmp_path / "state" / RUNNING_FILE).exists()


def test_under_journald_every_line_carries_its_priority(tmp_path: Path) -> None:
    """stdout and stderr are the journal stream (JOURNAL_STREAM names the file): the events
    are <6> info and <3> for the fault; a library's stderr lines are prefixed too."""
    # engaged at 10°, a 10 mV motor cannot hold it: a fault event while running
    cfg = write_config(tmp_path, sim={"initial_tilt_deg": 10.0},
                       safety={"engage_tilt_deg": 11, "max_tilt_deg": 12},
                       motor={"voltage_limit": 0.01})
    out = tmp_path / "journal"
    with open(out, "w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        r = subprocess.run([*GPCD, "start", "--config", str(cfg), "--duration", "1.5"],
                           stdout=f, stderr=f, env=env, timeout=20)
    assert r.returncode == 3
    lines = out.read_text().splitlines()
    assert lines and all(line[:1] == "<" and line[2] == ">" for line in lines), lines
    events = {json.loads(line[3:])["event"]: line[:3] for line in lines}
    assert events["starting"] == "<6>" and events["fault"] == "<3>"
    assert events["stopped"] == "<6>"


def test_a_librarys_stderr_under_journald_is_an_error_line(tmp_path: Path) -> None:
    out = tmp_path / "journal"
    code = ("import sys, warnings; from gpcd.runtime import logs; logs.journal_streams(); "
            "warnings.warn('deprecated thing'); print('two\\nlines', file=sys.stderr); "
            "print('<4>already prefixed', file=sys.stderr); print('plain out')")
    with open(out, "w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        subprocess.run([sys.executable, "-c", code], stdout=f, stderr=f, env=env, check=True)
    lines = out.read_text().splitlines()
    assert all(line[:1] == "<" and line[2] == ">" for line in lines), lines
    assert any(line.startswith("<3>") and "deprecated thing" in line for line in lines)
    assert "<3>two" in lines and "<3>lines" in lines and "<4>already prefixed" in lines
    assert "<6>plain out" in lines


def test_not_on_the_journal_no_prefix(tmp_path: Path) -> None:
    out = tmp_path / "plain"
    with open(out, "w") as f:
        env = {**os.environ, "JOURNAL_STREAM": "1:1"}
        subprocess.run([sys.executable, "-c",
                        "from gpcd.runtime import logs; logs.journal_streams(); logs.configure(); "
                        "logs.get().error('fault')"], stdout=f, env=env, check=True)
    assert json.loads(out.read_text())["event"] == "fault"


def test_the_detached_log_rotates(tmp_path: Path) -> None:
    """A log on fds 1 and 2 past max_bytes moves to .1 and a new file takes both fds."""
    log = tmp_path / "gpcd.log"
    code = (f"import os, sys; from pathlib import Path; from gpcd.runtime import logs\n"
            f"fd = os.open({str(log)!r}, os.O_WRONLY | os.O_CREAT | os.O_APPEND)\n"
            f"os.dup2(fd, 1); os.dup2(fd, 2)\n"
            f"logs.configure(sys.stdout, json_lines=True, rotate=Path({str(log)!r}),"
            f" max_bytes=2000)\n"
            f"for n in range(60): logs.get().info('tick', n=n)\n"
            f"print('from a library', file=sys.stderr, flush=True)\n")
    subprocess.run([sys.executable, "-c", code], check=True)
    older = log.with_name("gpcd.log.1")
    assert older.exists() and older.stat().st_size <= 2200
    assert log.stat().st_size <= 2200
    last = log.read_text().splitlines()
    assert last[-1] == "from a library" and json.loads(last[-2])["n"] == 59
    first_new = json.loads(last[0])["n"]
    assert json.loads(older.read_text().splitlines()[-1])["n"] == first_new - 1


def test_a_line_flushed_in_pieces_is_prefixed_once() -> None:
    import io

    inner = io.StringIO()
    stream = logs.PrefixedStream(inner, 3)  # type: ignore[arg-type]
    stream.write("progress: ")
    stream.flush()
    stream.write("50%")
    stream.flush()
    stream.write(" done\nnext\n")
    stream.write("tail")
    assert inner.getvalue() == "<3>progress: 50% done\n<3>next\n"
