"""``gpcd monitor``: the live view in a browser (:mod:`gpcd.tools.monitor`), read-only.

It listens on loopback only: from another machine, through an SSH tunnel
(``ssh -L 8765:127.0.0.1:8765 rig``, then http://127.0.0.1:8765/).
"""

from __future__ import annotations

import argparse
import os
import sys

from gpcd.cli import positive_float
from gpcd.errors import EXIT_OK, RuntimeFailure, UsageError

DEFAULT_LISTEN = "127.0.0.1:8765"
DEFAULT_RATE = 50.0
MAX_RATE = 1000.0
"""The most rows/s the page is sent [rows/s]: more than a browser draws."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("monitor", help="live view of the running daemon in a browser (read-only)")
    p.add_argument("--config", metavar="FILE", help="YAML config (default: packaged sim)")
    p.add_argument("--runtime-dir", metavar="DIR",
                   help="the daemon's runtime directory; the config is then not read")
    p.add_argument("--listen", metavar="HOST:PORT", default=DEFAULT_LISTEN,
                   help=f"loopback address to serve on (default {DEFAULT_LISTEN}; port 0: any)")
    p.add_argument("--rate", metavar="R", type=positive_float, default=DEFAULT_RATE,
                   help=f"most telemetry rows per second sent to the page (default "
                        f"{DEFAULT_RATE:g}, at most {MAX_RATE:g})")
    p.set_defaults(func=monitor)


def listen_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) on loopback; else a UsageError naming it."""
    from gpcd.tools.monitor.hosts import loopback_host

    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise UsageError(f"--listen {text}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    if not loopback_host(host):
        raise UsageError(f"--listen {text}: not a loopback address; the monitor has no "
                         "authentication, reach it from another machine through an SSH tunnel "
                         "(ssh -L 8765:127.0.0.1:8765 rig)")
    return host.strip("[]"), int(port)


def monitor(args: argparse.Namespace) -> int:
    from gpcd.commands.control import target

    if args.rate > MAX_RATE:
        raise UsageError(f"--rate {args.rate:g}: at most {MAX_RATE:g} rows/s")
    host, port = listen_address(args.listen)
    try:
        from gpcd.tools.monitor.server import serve
    except ImportError as exc:
        raise RuntimeFailure(f"the monitor needs {exc.name}: pip install 'gpcd[monitor]'"
                             ) from None
    runtime = target(args).runtime
    if os.geteuid() == 0:
        print("gpcd monitor: warning: running as root, which it does not need (a member of the "
              "daemon's group can read its feed)", file=sys.stderr)

    def ready(url: str) -> None:
        print(f"gpcd monitor on {url} (daemon on {runtime})", flush=True)

    try:
        serve(runtime, host, port, args.rate, ready)
    except OSError as exc:
        raise RuntimeFailure(f"cannot listen on {args.listen}: {exc.strerror or exc}") from None
    print("gpcd monitor stopped", file=sys.stderr)
    return EXIT_OK
