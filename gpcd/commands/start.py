"""``gpcd start [--duration S] [--detach] [--dry-run]``: run the control daemon."""

from __future__ import annotations

import argparse
import os
import sys

from gpcd.cli import add_common, config_of, positive_float
from gpcd.config import Config
from gpcd.errors import RuntimeFailure
from gpcd.runtime import daemon, logs, paths, safefile
from gpcd.runtime.pidfile import AlreadyRunning

LOG_FILE = "gpcd.log"
"""The detached daemon's log, in the runtime directory."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("start", help="run the control daemon (foreground unless --detach)")
    add_common(p, json_flag=False)
    p.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop safely after S seconds")
    p.add_argument("--detach", action="store_true",
                   help="run in the background; return once the loop runs")
    p.add_argument("--dry-run", action="store_true",
                   help="drive no motor (motor kind forced to none)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    options = daemon.Options(duration_s=args.duration, dry_run=args.dry_run)
    if args.detach:
        daemon.validate(config)  # bad input is exit 2 here, not an error from the child
        return _detach(config, options)
    logs.journal_streams()  # under journald every line, a library's too, gets its priority
    logs.configure()
    try:
        return daemon.run(config, options)
    except AlreadyRunning as exc:
        raise RuntimeFailure(str(exc)) from None


def _detach(config: Config, options: daemon.Options) -> int:
    """Double-fork; the parent returns once the child's loop runs, or with its error.

    The child's stdin is /dev/null; its events, as JSON lines, and anything it prints go to
    ``gpcd.log`` in the runtime directory, opened here (never through a link, never another
    user's file) and rotated to ``gpcd.log.1`` past :data:`logs.DETACHED_LOG_MAX_BYTES`."""
    runtime = paths.runtime_dir(config.runtime)
    runtime.mkdir(parents=True, exist_ok=True)
    safefile.check_folder(runtime)
    log_path = runtime / LOG_FILE
    log_fd = safefile.open_or_create(log_path, os.O_WRONLY | os.O_APPEND, 0o640)
    read_fd, write_fd = os.pipe()
    if os.fork() > 0:
        os.close(log_fd)
        os.close(write_fd)
        with os.fdopen(read_fd, "rb") as pipe:
            message = pipe.read().decode(errors="replace").strip()
        if message.startswith("ready "):
            print(f"gpcd started (pid {message.split()[1]})")
            return 0
        raise RuntimeFailure(message or "the daemon exited before its loop ran")
    os.close(read_fd)
    os.setsid()
    if os.fork() > 0:
        os._exit(0)
    os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)
    os.close(log_fd)
    logs.configure(sys.stdout, json_lines=True, rotate=log_path)

    parent = _ParentPipe(write_fd)
    status = 1
    try:
        status = daemon.run_detachable(config, options, parent.ready)
    except Exception as exc:  # before ready: through the pipe, the parent prints one line
        logs.get().error("failed", error=str(exc))
        parent.say(f"{exc}\n")
    finally:
        os._exit(status)


class _ParentPipe:
    """The detached daemon's one message to the parent waiting in ``gpcd start --detach``:
    "ready PID" once its loop runs, or the error that stopped it before. A parent gone meanwhile
    (Ctrl-C at start-up) is no fault of the daemon: the message is dropped."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def say(self, text: str) -> None:
        if self.fd < 0:
            return
        try:
            os.write(self.fd, text.encode())
        except OSError:
            pass
        os.close(self.fd)
        self.fd = -1

    def ready(self) -> None:
        self.say(f"ready {os.getpid()}\n")
