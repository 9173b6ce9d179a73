"""The control socket and the pid file, without a daemon: framing, refusals, peer credentials."""

from __future__ import annotations

import os
import shutil
import socket
import stat
import tempfile
import threading
from pathlib import Path
from typing import Any

import pytest

from gpcd.control import ControlServer, NoDaemon, request
from gpcd.pidfile import AlreadyRunning, PidFile, holder


def echo(req: dict[str, Any]) -> dict[str, Any]:
    if req["cmd"] == "boom":
        raise RuntimeError("kaput")
    return {"ok": True, "echo": req["cmd"]}


def serve_in_background(server: ControlServer, stop: threading.Event) -> threading.Thread:
    def run() -> None:
        while not stop.is_set():
            server.serve_once(0)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


@pytest.fixture
def server(tmp_path: Path) -> Any:
    srv = ControlServer(tmp_path / "run" / "control.sock", echo)
    stop = threading.Event()
    thread = serve_in_background(srv, stop)
    yield srv
    stop.set()
    thread.join()
    srv.close()


def test_round_trip_and_socket_mode(server: ControlServer) -> None:
    assert request(server.path, "status") == {"ok": True, "echo": "status"}
    assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o660


def test_bad_requests_get_an_error_not_a_crash(server: ControlServer) -> None:
    for payload in (b"not json\n", b"[1, 2]\n", b'{"cmd": 3}\n'):
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(3)
            s.connect(str(server.path))
            s.sendall(payload)
            answer = s.recv(4096)
        assert b'"ok": false' in answer, payload
    assert request(server.path, "boom")["error"].startswith("internal error: RuntimeError")


def test_a_silent_client_is_dropped_and_does_not_block_others(tmp_path: Path) -> None:
    srv = ControlServer(tmp_path / "c.sock", echo)
    idle = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    idle.connect(str(srv.path))
    now = 0
    srv.serve_once(now)
    assert len(srv.pending) == 1
    srv.serve_once(now + 2_000_000_000)  # past the client timeout
    assert srv.pending == []
    idle.close()
    srv.close()
    assert not srv.path.exists()


def test_no_daemon_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(NoDaemon, match="no gpcd daemon"):
        request(tmp_path / "missing.sock", "status")


def _ask_as(uid: int, gid: int, groups: list[int]) -> str:
    """The answer to a status request made by a child process with these credentials."""
    # a directory the other user can reach (pytest's tmp_path is 0700): only credentials decide
    folder = Path(tempfile.mkdtemp(prefix="gpcd-peer-"))
    os.chmod(folder, 0o755)
    server = ControlServer(folder / "control.sock", echo)
    os.chmod(server.path, 0o666)
    stop = threading.Event()
    thread = serve_in_background(server, stop)
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        try:
            os.setgroups(groups)
            os.setgid(gid)
            os.setuid(uid)
            os.write(write_fd, repr(request(server.path, "status")).encode())
        finally:
            os._exit(0)
    os.close(write_fd)
    with os.fdopen(read_fd) as f:
        answer = f.read()
    os.waitpid(pid, 0)
    stop.set()
    thread.join()
    server.close()
    shutil.rmtree(folder)
    return answer


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user")
def test_peer_credentials_decide() -> None:
    # another user and group: refused
    assert "permission denied" in _ask_as(65534, 65534, [])
    # another user whose supplementary groups include the daemon's group: allowed
    assert "'ok': True" in _ask_as(65534, 65534, [os.getegid()])


def test_pid_file_is_exclusive_and_a_stale_one_is_taken_over(tmp_path: Path) -> None:
    path = tmp_path / "gpcd.pid"
    path.write_text("424242\n")  # stale: nobody holds its lock
    assert holder(path) is None
    first = PidFile(path)
    first.acquire()
    assert holder(path) == os.getpid()
    with pytest.raises(AlreadyRunning, match=f"pid {os.getpid()}"):
        PidFile(path).acquire()
    first.release()
    assert not path.exists() and holder(path) is None
