"""The control socket and the pid file, without a daemon: framing, refusals, peer credentials."""

from __future__ import annotations

import json
import os
import shutil
import socket
import stat
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from gpcd.runtime.control_socket import (
    FIRST_BYTE_TIMEOUT_NS,
    MAX_PENDING,
    ControlError,
    ControlServer,
    NoDaemon,
    request,
)
from gpcd.runtime.pidfile import AlreadyRunning, PidFile, holder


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
    srv.serve_once(now + FIRST_BYTE_TIMEOUT_NS + 1)  # past the first-byte deadline
    assert not srv.pending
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
    answer = _status_from_child(server.path, uid, gid, groups)
    stop.set()
    thread.join()
    server.close()
    shutil.rmtree(folder)
    return answer


def _status_from_child(path: Path, uid: int, gid: int, groups: list[int],
                       timeout_s: float = 3.0) -> str:
    """What a child process with these credentials is told when it asks ``path`` for status:
    the answer's repr, or the error's class and text."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        try:
            os.setgroups(groups)
            os.setgid(gid)
            os.setuid(uid)
            try:
                said = repr(request(path, "status", timeout_s=timeout_s))
            except ControlError as exc:
                said = f"{exc.__class__.__name__}: {exc}"
            os.write(write_fd, said.encode())
        finally:
            os._exit(0)
    os.close(write_fd)
    with os.fdopen(read_fd) as f:
        answer = f.read()
    os.waitpid(pid, 0)
    return answer


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become another user")
def test_peer_credentials_decide() -> None:
    # another user and group: refused, and the client says so (not a missing key, not "no daemon")
    assert _ask_as(65534, 65534, []).startswith("PermissionDenied: permission denied")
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


def _raw_ask(path: Path, payload: bytes) -> dict[str, Any]:
    """Send ``payload`` as it is and return the answer line, parsed."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(3)
        s.connect(str(path))
        s.sendall(payload)
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    answer: dict[str, Any] = json.loads(data)
    return answer


def test_a_request_nested_3000_deep_is_an_error_answer(tmp_path: Path) -> None:
    """It used to raise RecursionError out of serve_once (the daemon latched a fault)."""
    srv = ControlServer(tmp_path / "c.sock", echo)
    # 3000 opening brackets fit in MAX_REQUEST; the parser recursed into them before failing
    deep = b'{"cmd": "status", "x": ' + b"[" * 3000 + b"\n"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.connect(str(srv.path))
        s.sendall(deep)
        for _ in range(10):
            srv.serve_once(0)  # must not raise
        answer = json.loads(s.recv(4096))
    assert answer["ok"] is False and "nested too deep" in answer["error"]
    srv.close()


def test_bad_requests_of_every_shape_get_an_error_and_the_server_stays_up(
        server: ControlServer) -> None:
    cases = {
        b'{"cmd": "status", "x": ' + b"[" * 1000 + b"]" * 1000 + b"}\n": "nested too deep",
        b'{"cmd": "' + b"x" * 10_000 + b'"}\n': "longer than 4096 bytes",
        b"x" * 10_000: "longer than 4096 bytes",  # no newline at all
        b'{"cmd": "status"': "not JSON",  # half a request, then EOF
        b'"status"\n': "must be",
        b"\xff\xfe\n": "not JSON",
    }
    for payload, why in cases.items():
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(3)
            s.connect(str(server.path))
            s.sendall(payload)
            s.shutdown(socket.SHUT_WR)
            answer = json.loads(s.recv(4096))
        assert answer["ok"] is False and why in answer["error"], (payload[:40], answer)
    assert request(server.path, "status") == {"ok": True, "echo": "status"}


def test_an_answer_that_cannot_be_encoded_is_an_error_answer(tmp_path: Path) -> None:
    srv = ControlServer(tmp_path / "c.sock", lambda req: {"ok": True, "bad": object()})
    stop = threading.Event()
    thread = serve_in_background(srv, stop)
    try:
        assert request(srv.path, "status")["error"].startswith("internal error: TypeError")
    finally:
        stop.set()
        thread.join()
        srv.close()


def serve_on_real_time(server: ControlServer, stop: threading.Event) -> threading.Thread:
    """serve_once at about 1 kHz on the monotonic clock, as the daemon's slack would."""
    def run() -> None:
        while not stop.is_set():
            server.serve_once(time.monotonic_ns())
            time.sleep(0.001)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


@pytest.fixture
def real_time_server(tmp_path: Path) -> Any:
    srv = ControlServer(tmp_path / "c.sock", echo)
    stop = threading.Event()
    thread = serve_on_real_time(srv, stop)
    yield srv
    stop.set()
    thread.join()
    srv.close()


def test_twenty_idle_connections_do_not_starve_status(real_time_server: ControlServer) -> None:
    """They used to hold all 8 slots for 1 s each, and the backlog refused the rest."""
    idle = []
    for _ in range(20):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(1)
        s.connect(str(real_time_server.path))
        idle.append(s)
    try:
        time.sleep(0.05)  # all accepted and waiting
        for _ in range(5):
            t0 = time.monotonic()
            assert request(real_time_server.path, "status") == {"ok": True, "echo": "status"}
            assert time.monotonic() - t0 < 0.3  # it was ~1 s, or EAGAIN
    finally:
        for s in idle:
            s.close()


def test_many_idle_connections_are_evicted_oldest_first(tmp_path: Path) -> None:
    """More idle clients than slots: each new connection takes the oldest silent one's slot,
    so a real request is never locked out, however many idle ones there are."""
    srv = ControlServer(tmp_path / "c.sock", echo)
    idle = []
    try:
        for _ in range(MAX_PENDING + 10):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(3)
            s.connect(str(srv.path))
            idle.append(s)
        for _ in range(20):
            srv.serve_once(0)
        assert len(srv.pending) == MAX_PENDING
        assert idle[0].recv(1) == b""  # the oldest was dropped
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(3)
            s.connect(str(srv.path))
            s.sendall(b'{"cmd": "status"}\n')
            for _ in range(3):
                srv.serve_once(0)
            assert json.loads(s.recv(4096)) == {"ok": True, "echo": "status"}
    finally:
        for s in idle:
            s.close()
        srv.close()


def test_a_hundred_concurrent_clients_with_twenty_idle_all_get_answers(
        real_time_server: ControlServer) -> None:
    """A full listen backlog (EAGAIN on connect) is retried; none of the 100 fails."""
    idle = []
    for _ in range(20):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(real_time_server.path))
        idle.append(s)
    answers: list[Any] = []
    lock = threading.Lock()

    def client() -> None:
        try:
            result: Any = request(real_time_server.path, "status", timeout_s=5.0)
        except Exception as exc:  # noqa: BLE001 - counted below
            result = exc
        with lock:
            answers.append(result)

    threads = [threading.Thread(target=client) for _ in range(100)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.monotonic() - t0
    for s in idle:
        s.close()
    failures = [a for a in answers if not isinstance(a, dict)]
    assert not failures and len(answers) == 100, failures[:3]
    assert elapsed < 3.0
    t0 = time.monotonic()
    assert request(real_time_server.path, "status")["ok"] is True
    assert time.monotonic() - t0 < 0.3  # it was ~1 s, or EAGAIN


def test_a_full_backlog_is_retried_until_the_server_accepts(tmp_path: Path) -> None:
    path = tmp_path / "b.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen(0)
    fillers = []
    while True:  # fill the backlog until connects fail with EAGAIN
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.connect(str(path))
        except BlockingIOError:
            s.close()
            break
        fillers.append(s)

    def late_server() -> None:
        time.sleep(0.2)
        for _ in range(len(fillers) + 1):
            conn, _ = listener.accept()
            conn.settimeout(2)
            if conn.recv(4096):
                conn.sendall(b'{"ok": true, "late": true}\n')
            conn.close()

    thread = threading.Thread(target=late_server, daemon=True)
    thread.start()
    for s in fillers:
        s.close()  # still queued: the server accepts and reads them first
    assert request(path, "status", timeout_s=3.0) == {"ok": True, "late": True}
    thread.join()
    listener.close()


def test_an_idle_server_allocates_nothing_that_lasts(tmp_path: Path) -> None:
    srv = ControlServer(tmp_path / "c.sock", echo)
    for _ in range(1000):
        srv.serve_once(0)
    before = sys.getallocatedblocks()
    for _ in range(20_000):
        srv.serve_once(0)
    assert sys.getallocatedblocks() - before < 20
    srv.close()


def test_a_socket_we_cannot_reach_is_permission_denied_not_no_daemon(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root to become another user")
    folder = Path(tempfile.mkdtemp(prefix="gpcd-perm-"))
    server = ControlServer(folder / "control.sock", echo)  # 0660 root:root
    os.chmod(folder, 0o755)
    said = _status_from_child(server.path, 65534, 65534, [], timeout_s=1.0)
    server.close()
    shutil.rmtree(folder)
    assert said.startswith("PermissionDenied: permission denied"), said


def test_an_operator_finds_the_system_daemon(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Non-root, no socket in the own runtime directory: the system service's is used."""
    from gpcd.config import RuntimeConfig
    from gpcd.runtime import paths

    system = tmp_path / "run-gpcd"
    monkeypatch.setattr(paths, "SYSTEM_RUNTIME_DIR", system)
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    env = {"XDG_RUNTIME_DIR": str(tmp_path / "xdg")}
    own = tmp_path / "xdg" / "gpcd"
    cfg = RuntimeConfig()
    assert paths.control_dir(cfg, env) == own  # no system daemon either: the own one
    system.mkdir()
    assert paths.control_dir(cfg, env) == system
    own.mkdir(parents=True)
    (own / paths.SOCKET_FILE).touch()  # the operator's own daemon comes first
    assert paths.control_dir(cfg, env) == own
    named = RuntimeConfig(runtime_dir=str(tmp_path / "named"))
    assert paths.control_dir(named, env) == tmp_path / "named"
    assert paths.control_dir(cfg, {**env, "RUNTIME_DIRECTORY": str(own)}) == own
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    assert paths.control_dir(cfg, env) == paths.runtime_dir(cfg, env)


def test_a_connection_dropped_before_its_request_was_read_is_retried(tmp_path: Path) -> None:
    """Under load a client can lose the first-byte race (or its slot) before its line
    arrives; the server never acted on it, so the client asks again instead of failing."""
    path = tmp_path / "r.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen(4)
    seen: list[bytes] = []

    def drop_then_answer() -> None:
        first, _ = listener.accept()
        first.close()  # dropped unread, as an expired or evicted client is
        conn, _ = listener.accept()
        conn.settimeout(2)
        seen.append(conn.recv(4096))
        conn.sendall(b'{"ok": true, "second": true}\n')
        conn.close()

    thread = threading.Thread(target=drop_then_answer, daemon=True)
    thread.start()
    assert request(path, "status", timeout_s=3.0) == {"ok": True, "second": True}
    thread.join()
    assert seen == [b'{"cmd": "status"}\n']
    listener.close()
