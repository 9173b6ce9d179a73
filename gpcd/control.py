"""The control socket: a Unix stream socket in the runtime directory, served in the loop's slack.

One JSON object per line each way: ``{"cmd": "status"}`` → ``{"ok": true, ...}``. The server is
non-blocking and bounded: each slack slice accepts at most one connection and answers at most one
complete request, so a client can never stall the loop. The socket is mode 0660; peers are
checked by their kernel credentials (SO_PEERCRED): root, our user, or a member of our group.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

MAX_REQUEST = 4096
MAX_PENDING = 8
"""Connections accepted and not yet answered; more wait in the listen backlog."""
CLIENT_TIMEOUT_NS = 1_000_000_000
Handler = Callable[[dict[str, Any]], dict[str, Any]]


class NoDaemon(Exception):
    """Nothing answers on the runtime directory's socket."""


SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
"""Linux ≥ 4.13: the peer's supplementary groups (Python names no constant for it)."""


def peer_allowed(conn: socket.socket) -> bool:
    """Root, our own user, or a process whose primary or supplementary groups include ours.

    The groups come from the kernel (SO_PEERGROUPS), not /proc: under systemd's
    ProtectProc=invisible the daemon cannot see other users' processes.
    """
    _, uid, gid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                      struct.calcsize("3i")))
    ours = os.getegid()
    if uid in (0, os.geteuid()) or gid == ours:
        return True
    try:
        # 1024 bytes, 256 gids, is the most Python reads
        raw = conn.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 1024)
    except OSError:
        return False
    return ours in struct.unpack(f"{len(raw) // 4}I", raw)


class _Pending:
    __slots__ = ("conn", "buf", "deadline_ns")

    def __init__(self, conn: socket.socket, deadline_ns: int) -> None:
        self.conn = conn
        self.buf = b""
        self.deadline_ns = deadline_ns


class ControlServer:
    """Listens on ``path``; :meth:`serve_once` does one bounded slice of work."""

    def __init__(self, path: Path, handler: Handler) -> None:
        self.path = path
        self.handler = handler
        self.pending: list[_Pending] = []
        self.refused = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            path.unlink()  # a stale socket: the pid file lock already proved nobody serves it
        except FileNotFoundError:
            pass
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o117)
        try:
            self.sock.bind(str(path))
        finally:
            os.umask(old)
        os.chmod(path, 0o660)
        self.sock.listen(8)
        self.sock.setblocking(False)

    def serve_once(self, now_ns: int) -> bool:
        """Accept one connection and/or answer one request; True if anything was done."""
        did = False
        conn: socket.socket | None = None
        if len(self.pending) < MAX_PENDING:
            try:
                conn, _ = self.sock.accept()
            except OSError:  # nothing waiting (EAGAIN), or ECONNABORTED, EMFILE: try next slice
                conn = None
        if conn is not None:
            did = True
            if peer_allowed(conn):
                conn.setblocking(False)
                self.pending.append(_Pending(conn, now_ns + CLIENT_TIMEOUT_NS))
            else:
                self.refused += 1
                self._reply(conn, {"ok": False, "error": "permission denied"})
        for p in self.pending:
            try:
                chunk = p.conn.recv(MAX_REQUEST)
            except (BlockingIOError, InterruptedError):
                if now_ns > p.deadline_ns:
                    self._drop(p)
                    return True
                continue
            except OSError:
                self._drop(p)
                return True
            p.buf += chunk
            if not chunk or b"\n" in p.buf or len(p.buf) >= MAX_REQUEST:
                self.pending.remove(p)
                self._reply(p.conn, self._answer(p.buf))
                return True
        return did

    def _answer(self, raw: bytes) -> dict[str, Any]:
        try:
            request = json.loads(raw.split(b"\n", 1)[0] or b"null")
        except ValueError:
            return {"ok": False, "error": "request is not JSON"}
        if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
            return {"ok": False, "error": 'request must be {"cmd": "..."}'}
        try:
            return self.handler(request)
        except Exception as exc:  # a bug in a handler must not take the loop down
            return {"ok": False, "error": f"internal error: {exc.__class__.__name__}: {exc}"}

    def _reply(self, conn: socket.socket, response: dict[str, Any]) -> None:
        try:
            conn.send(json.dumps(response).encode() + b"\n", socket.MSG_DONTWAIT)
        except OSError:
            pass
        conn.close()

    def _drop(self, p: _Pending) -> None:
        self.pending.remove(p)
        p.conn.close()

    def close(self) -> None:
        for p in list(self.pending):
            self._drop(p)
        self.sock.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def request(path: Path, cmd: str, timeout_s: float = 3.0, **fields: Any) -> dict[str, Any]:
    """Send one request to the daemon at ``path`` and return its answer."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    sock.settimeout(timeout_s)
    try:
        try:
            sock.connect(str(path))
        except (FileNotFoundError, ConnectionRefusedError):
            raise NoDaemon(f"no gpcd daemon is running on {path.parent}") from None
        except PermissionError:
            raise NoDaemon(f"no permission to talk to gpcd on {path.parent} "
                           "(join the daemon's group)") from None
        sock.sendall(json.dumps({"cmd": cmd, **fields}).encode() + b"\n")
        deadline = time.monotonic() + timeout_s
        data = b""
        while b"\n" not in data:
            if time.monotonic() > deadline:
                raise TimeoutError(f"gpcd on {path.parent} did not answer within {timeout_s} s")
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    except TimeoutError:
        raise TimeoutError(f"gpcd on {path.parent} did not answer within {timeout_s} s") from None
    except ConnectionError:  # the daemon exited between connect and answer
        raise NoDaemon(f"gpcd on {path.parent} went away without answering") from None
    finally:
        sock.close()
    if not data:
        raise NoDaemon(f"gpcd on {path.parent} closed the connection without answering")
    answer: dict[str, Any] = json.loads(data.split(b"\n", 1)[0])
    return answer
