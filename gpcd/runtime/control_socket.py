"""The control socket: a Unix stream socket in the runtime directory, served in the loop's slack.

One JSON object per line each way: ``{"cmd": "status"}`` → ``{"ok": true, ...}``. The server is
non-blocking and bounded: each slack slice asks epoll (timeout 0) what is ready, accepts at most
:data:`ACCEPTS_PER_SLICE` connections, reads the ready ones, and answers at most one complete
request, so a client can never stall the loop and an idle server makes a single system call.
Idle clients cannot lock others out: a connection must send its first byte within
:data:`FIRST_BYTE_TIMEOUT_NS`, and when every slot is taken the oldest silent one makes room.
A request is bounded in size (:data:`MAX_REQUEST`) and nesting (:data:`MAX_BRACKETS`); a bad one
gets an error answer, never a fault. The socket is mode 0660; peers are checked by their kernel
credentials (SO_PEERCRED): root, our user, or a member of our group.
"""

from __future__ import annotations

import json
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gpcd.errors import GpcdError

MAX_REQUEST = 4096
"""Longest request line [bytes]."""
MAX_BRACKETS = 16
"""Most ``[`` and ``{`` in a request: bounds its JSON depth before the parser recurses."""
MAX_PENDING = 32
"""Connections accepted and not yet answered; more wait in the listen backlog."""
BACKLOG = 128
"""Connections the kernel queues before clients see EAGAIN (which :func:`request` retries)."""
ACCEPTS_PER_SLICE = 8
"""Connections accepted per slice: each costs an accept, a credential check, a read."""
FIRST_BYTE_TIMEOUT_NS = 200_000_000
"""A client that has sent nothing this long after its accept is dropped [ns]. The client of
:func:`request` sends its line right after connect, before the daemon even accepts."""
REQUEST_TIMEOUT_NS = 1_000_000_000
"""A request not complete this long after its accept is dropped [ns]."""
DENIED = "permission denied"
"""The error the server answers a peer its credentials refuse."""
CONNECT_RETRY_S = (0.002, 0.05)
"""First and longest pause between connects while the listen backlog is full [s]."""
Handler = Callable[[dict[str, Any]], dict[str, Any]]


class ControlError(GpcdError):
    """Talking to the daemon failed; the message says why, in one line."""


class NoDaemon(ControlError):
    """Nothing answers on the runtime directory's socket."""


class PermissionDenied(ControlError):
    """The socket's mode, or the daemon's check of our credentials, refused us."""


class NoAnswer(ControlError, TimeoutError):
    """The daemon did not answer (or accept) within the timeout."""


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
    __slots__ = ("conn", "fd", "buf", "accepted_ns", "deadline_ns")

    def __init__(self, conn: socket.socket, now_ns: int) -> None:
        self.conn = conn
        self.fd = conn.fileno()
        self.buf = b""
        self.accepted_ns = now_ns
        self.deadline_ns = now_ns + FIRST_BYTE_TIMEOUT_NS


def listen_local(path: Path, kind: int, backlog: int) -> socket.socket:
    """A non-blocking Unix socket of ``kind`` listening at ``path``, mode 0660 from its creation
    (the umask around the bind: no moment of wider access), its folder made; a socket left
    there is replaced — the pid file's lock already proved nobody serves it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    sock = socket.socket(socket.AF_UNIX, kind | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
    old = os.umask(0o117)
    try:
        sock.bind(str(path))
    finally:
        os.umask(old)
    os.chmod(path, 0o660)
    sock.listen(backlog)
    return sock


def close_local(sock: socket.socket, path: Path) -> None:
    """Close a socket of :func:`listen_local` and remove its file (gone already: fine)."""
    sock.close()
    try:
        path.unlink()
    except FileNotFoundError:
        pass


class ControlServer:
    """Listens on ``path``; :meth:`serve_once` does one bounded slice of work."""

    def __init__(self, path: Path, handler: Handler) -> None:
        self.path = path
        self.handler = handler
        self.pending: dict[int, _Pending] = {}
        """Accepted, request not complete yet, by file descriptor, oldest first."""
        self.complete: deque[_Pending] = deque()
        """Complete requests waiting for their answer, oldest first."""
        self.refused = 0
        self.sock = listen_local(path, socket.SOCK_STREAM, BACKLOG)
        self.poller = select.epoll()
        self.poller.register(self.sock.fileno(), select.EPOLLIN)

    def serve_once(self, now_ns: int) -> bool:
        """One bounded slice: expire a late client, accept and read what is ready, answer at
        most one complete request. True if anything was done."""
        did = self._expire(now_ns)
        listening = self.sock.fileno()
        for fd, _ in self.poller.poll(0):
            did = True
            if fd == listening:
                self._accept(now_ns)
            elif fd in self.pending:
                self._read(self.pending[fd])
        if self.complete:
            p = self.complete.popleft()
            self._send(p.conn, self._answer(p.buf))
            did = True
        return did

    def _expire(self, now_ns: int) -> bool:
        late = None
        for p in self.pending.values():
            if now_ns > p.deadline_ns:
                late = p
                break
        if late is None:
            return False
        self._drop(late)
        return True

    def _accept(self, now_ns: int) -> None:
        for _ in range(ACCEPTS_PER_SLICE):
            victim = None
            if len(self.pending) + len(self.complete) >= MAX_PENDING:
                victim = self._oldest_silent()
                if victim is None:
                    return  # the rest waits in the backlog until an answer frees a slot
            try:
                conn, _ = self.sock.accept()
            except OSError:  # nothing waiting (EAGAIN), or ECONNABORTED, EMFILE: next slice
                return
            try:
                allowed = peer_allowed(conn)
            except OSError:
                conn.close()
                continue
            if not allowed:
                self.refused += 1
                self._send(conn, self._encode({"ok": False, "error": DENIED}))
                continue
            if victim is not None:  # every slot taken: the oldest silent client makes room
                self._drop(victim)
            conn.setblocking(False)
            p = _Pending(conn, now_ns)
            self.pending[p.fd] = p
            self.poller.register(p.fd, select.EPOLLIN)
            self._read(p)  # a client of request() has sent its line already

    def _oldest_silent(self) -> _Pending | None:
        """The oldest accepted client that has sent nothing, if any."""
        for p in self.pending.values():
            if not p.buf:
                return p
        return None

    def _read(self, p: _Pending) -> None:
        try:
            chunk = p.conn.recv(MAX_REQUEST)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(p)
            return
        if not chunk and not p.buf:  # closed without a word: nobody to answer
            self._drop(p)
            return
        if not p.buf:
            p.deadline_ns = p.accepted_ns + REQUEST_TIMEOUT_NS
        p.buf += chunk
        if not chunk or b"\n" in chunk or len(p.buf) > MAX_REQUEST:
            self._forget(p)
            self.complete.append(p)

    def _answer(self, raw: bytes) -> bytes:
        """The encoded answer line to the request in ``raw``; never raises."""
        line = raw.split(b"\n", 1)[0]
        if len(line) > MAX_REQUEST:
            return self._encode({"ok": False, "error": f"request longer than {MAX_REQUEST} bytes"})
        if line.count(b"[") + line.count(b"{") > MAX_BRACKETS:
            return self._encode({"ok": False, "error": f"request nested too deep (more than "
                                 f"{MAX_BRACKETS} brackets)"})
        try:
            request = json.loads(line or b"null")
        except (ValueError, RecursionError):
            return self._encode({"ok": False, "error": "request is not JSON"})
        if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
            return self._encode({"ok": False, "error": 'request must be {"cmd": "..."}'})
        try:
            return self._encode(self.handler(request))
        except Exception as exc:  # a bug in a handler must not take the loop down
            return self._encode({"ok": False,
                                 "error": f"internal error: {exc.__class__.__name__}: {exc}"})

    @staticmethod
    def _encode(response: dict[str, Any]) -> bytes:
        return json.dumps(response).encode() + b"\n"

    def _send(self, conn: socket.socket, line: bytes) -> None:
        try:
            conn.send(line, socket.MSG_DONTWAIT)
        except OSError:
            pass
        conn.close()

    def _forget(self, p: _Pending) -> None:
        del self.pending[p.fd]
        try:
            self.poller.unregister(p.fd)
        except OSError:
            pass

    def _drop(self, p: _Pending) -> None:
        self._forget(p)
        p.conn.close()

    def close(self) -> None:
        for p in list(self.pending.values()):
            self._drop(p)
        while self.complete:
            self.complete.popleft().conn.close()
        self.poller.close()
        close_local(self.sock, self.path)


def request(path: Path, cmd: str, timeout_s: float = 3.0, **fields: Any) -> dict[str, Any]:
    """Send one request to the daemon at ``path`` and return its answer.

    The server acts on a request only once it has all of it, and answers in the same slice,
    so a connection closed before any answer (dropped while our line was still on its way, a
    full backlog) was never acted on: it is retried, as a full backlog is, until ``timeout_s``
    [s]. Raises :class:`NoDaemon`, :class:`PermissionDenied` (the socket's mode, or the
    daemon's check of our credentials), :class:`NoAnswer` (nothing within ``timeout_s``), or
    :class:`ControlError`.
    """
    where = path.parent
    deadline = time.monotonic() + timeout_s
    line = json.dumps({"cmd": cmd, **fields}).encode() + b"\n"
    backoff = _Backoff(deadline)
    while not (data := _exchange(path, line, deadline, timeout_s)):
        if not backoff.wait():
            raise NoDaemon(f"gpcd on {where} closed the connection without answering")
    if b"\n" not in data:
        raise NoDaemon(f"gpcd on {where} went away in the middle of its answer")
    try:
        answer = json.loads(data.split(b"\n", 1)[0])
    except ValueError:
        raise ControlError(f"gpcd on {where} answered something that is not JSON") from None
    if not isinstance(answer, dict):
        raise ControlError(f"gpcd on {where} answered something that is not an object")
    if answer.get("ok") is False and answer.get("error") == DENIED:
        raise PermissionDenied(
            f"permission denied: gpcd on {where} refuses uid {os.geteuid()} (it accepts root, "
            "its own user and members of its group)")
    return answer


class _Backoff:
    """The pauses between a client's retries: from ``CONNECT_RETRY_S[0]``, doubling up to
    ``CONNECT_RETRY_S[1]`` [s], never past ``deadline`` (``time.monotonic()`` seconds)."""

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline
        self.pause = CONNECT_RETRY_S[0]

    def wait(self) -> bool:
        """Sleep the next pause and return True; False, without sleeping, past the deadline."""
        if time.monotonic() + self.pause > self.deadline:
            return False
        time.sleep(self.pause)
        self.pause = min(2 * self.pause, CONNECT_RETRY_S[1])
        return True


def _exchange(path: Path, line: bytes, deadline: float, timeout_s: float) -> bytes:
    """Connect, send ``line``, read up to the answer's newline; b"" if closed unanswered."""
    sock = _connect(path, deadline, timeout_s)
    data = b""
    try:
        try:
            sock.sendall(line)
        except ConnectionError:
            pass  # closed before our line was read: a refusal may still be there to be read
        while b"\n" not in data:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            sock.settimeout(left)
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    except TimeoutError:
        raise NoAnswer(f"gpcd on {path.parent} did not answer within {timeout_s:g} s") from None
    except ConnectionError:  # reset: dropped with our line unread, or the daemon exited
        pass
    finally:
        sock.close()
    return data


def _connect(path: Path, deadline: float, timeout_s: float) -> socket.socket:
    """A socket connected to ``path``, retrying briefly while the listen backlog is full."""
    backoff = _Backoff(deadline)
    while True:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        sock.settimeout(max(0.001, deadline - time.monotonic()))
        try:
            sock.connect(str(path))
            return sock
        except BlockingIOError:  # EAGAIN: the backlog is full, the daemon drains it each slice
            sock.close()
            if not backoff.wait():
                raise NoAnswer(f"gpcd on {path.parent} accepted no connection within "
                               f"{timeout_s:g} s (its listen backlog stayed full)") from None
        except (FileNotFoundError, ConnectionRefusedError):
            sock.close()
            raise NoDaemon(f"no gpcd daemon is running on {path.parent}") from None
        except PermissionError:
            sock.close()
            raise PermissionDenied(f"permission denied: cannot reach {path} (join the daemon's "
                                   "group, or use sudo)") from None
        except TimeoutError:
            sock.close()
            raise NoAnswer(f"gpcd on {path.parent} accepted no connection within "
                           f"{timeout_s:g} s") from None
        except BaseException:
            sock.close()
            raise
