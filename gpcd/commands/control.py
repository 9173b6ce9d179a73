"""``gpcd status | stop | arm | reset``: talk to the running daemon over its control socket.

Exit statuses scripts rely on: ``status`` 0, 3 when the daemon is in a fault, 1 when none runs
(``--json`` then prints ``{"state": "not running"}``); ``stop`` 0, also when no daemon runs;
``arm`` when already armed and ``reset`` with nothing latched 0 with a message. "Permission
denied" is said as such (exit 1). ``--runtime-dir DIR`` finds the daemon without reading the
config, so a daemon can be stopped after its config file has been edited into an error.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpcd.cli import add_common, config_of, print_json
from gpcd.errors import EXIT_FAULT, EXIT_OK, RuntimeFailure, UsageError
from gpcd.runtime import faultlatch, paths
from gpcd.runtime.control_socket import NoDaemon, request
from gpcd.runtime.pidfile import holder

STOP_TIMEOUT_S = 10.0
"""How long ``stop`` waits for the daemon to release its pid file [s]."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    for name, func, text in (
            ("status", status, "the daemon's state, timing and sensors"),
            ("stop", stop, "stop the daemon safely; returns once it has exited"),
            ("arm", arm, "disarmed -> idle: the controller engages near upright"),
            ("reset", reset, "clear a latched fault (the daemon returns to disarmed)")):
        p = sub.add_parser(name, help=text)
        add_runtime_dir(p)
        p.set_defaults(func=func)


def add_runtime_dir(parser: argparse.ArgumentParser) -> None:
    """``--config``, ``--json`` and ``--runtime-dir DIR`` (then the config is not read)."""
    add_common(parser)
    parser.add_argument("--runtime-dir", metavar="DIR",
                        help="the daemon's runtime directory (its socket and pid file); "
                             "the config is then not read")


@dataclass(frozen=True)
class Target:
    """Where the daemon is looked for."""

    runtime: Path
    """Its runtime directory: control socket and pid file."""
    state: Path | None
    """Its state directory (the fault latch), when known: from the config, and only when the
    config's own runtime directory is the one talked to."""

    @property
    def socket(self) -> Path:
        return self.runtime / paths.SOCKET_FILE


def target(args: argparse.Namespace) -> Target:
    """``--runtime-dir`` as given, else the config's (:func:`gpcd.runtime.paths.control_dir`)."""
    if args.runtime_dir:
        if args.config:
            raise UsageError("--runtime-dir and --config exclude each other")
        return Target(Path(args.runtime_dir), None)
    config = config_of(args)
    runtime = paths.control_dir(config.runtime)
    own = runtime == paths.runtime_dir(config.runtime)
    return Target(runtime, paths.state_dir(config.runtime) if own else None)


def _ask(where: Target, cmd: str) -> dict[str, Any]:
    """The daemon's answer, ``ok`` removed. A ControlError passes through: each command says
    what no daemon means to it, and a refusal is exit 1 as it is; a refused command is a
    RuntimeFailure."""
    answer = request(where.socket, cmd)
    if not answer.get("ok"):
        raise RuntimeFailure(f"{cmd} refused: {answer.get('error')}")
    answer.pop("ok")
    return answer


def status(args: argparse.Namespace) -> int:
    where = target(args)
    try:
        answer = _ask(where, "status")
    except NoDaemon as exc:
        if args.json:
            print_json({"state": "not running"})
        raise RuntimeFailure(str(exc)) from None
    if args.json:
        print_json(answer)
    else:
        print_status(answer)
    return EXIT_FAULT if answer["state"] == "fault" else EXIT_OK


def _us(p: dict[str, float | None]) -> str:
    """p50 / p99 / max of a percentile dict [µs], "n/a" where none."""
    return ", ".join(f"{k} {'n/a' if p[k] is None else p[k]}"
                     for k in ("p50", "p99", "max")) + " us"


def print_status(answer: dict[str, Any]) -> None:
    """The human form of a status answer: the contract's fields, the commanded torque (the
    commissioning step watches its sign), dry run, work time, telemetry, driver warnings."""
    print(f"state        {answer['state']}"
          + (f" ({answer['fault_reason']})" if answer.get("fault_reason") else ""))
    if "dry_run" in answer:
        print(f"dry run      {'yes: no motor is driven' if answer['dry_run'] else 'no'}")
    theta = answer["theta1_deg"]
    print(f"theta1       {'n/a' if theta is None else f'{theta:+.3f} deg'}")
    torque = answer.get("torque_nm")
    if torque is not None:
        print(f"torque       {torque:+.4f} N*m commanded")
    print(f"cycles       {answer['cycles']} at {answer['period_s']:g} s, "
          f"{answer['overruns']} overruns, up {answer['uptime_s']:.1f} s")
    if answer.get("qp_fallbacks") is not None:  # controller.kind cgpc
        print(f"qp fallbacks {answer['qp_fallbacks']} cycles (the QP failed or hit its cap: "
              "the clamped gpc law applied)")
    print(f"wake latency {_us(answer['wake_latency_us'])}")
    if answer.get("work_us"):
        print(f"work         {_us(answer['work_us'])}")
    if "telemetry" in answer:
        t = answer["telemetry"]
        if isinstance(t, dict):
            rest = ", ".join(f"{k} {v}" for k, v in t.items() if k != "path")
            print(f"telemetry    {t.get('path')}: {rest}")
        else:
            print(f"telemetry    {'none' if t is None else t}")
    for role, counters in answer["drivers"].items():
        rest = ", ".join(f"{k} {v}" for k, v in counters.items() if k not in ("kind", "warning"))
        print(f"{role:<12} {counters['kind']}: {rest}")
        if counters.get("warning") is not None:
            print(f"{'':<12} warning: {counters['warning']}")


def stop(args: argparse.Namespace) -> int:
    """Ask for a safe stop and wait until the daemon has released its pid file; say in which
    state it ended ("stopping" after a clean stop, "fault" when a fault is latched)."""
    where = target(args)
    try:
        answer = _ask(where, "stop")
    except NoDaemon:
        if args.json:
            print_json({"state": "not running"})
        else:
            print(f"gpcd is not running on {where.runtime}")
        return EXIT_OK
    pid = answer["pid"]
    pid_path = where.runtime / paths.PID_FILE
    deadline = time.monotonic() + STOP_TIMEOUT_S
    while holder(pid_path) is not None:
        if time.monotonic() > deadline:
            raise RuntimeFailure(f"gpcd (pid {pid}) did not exit within {STOP_TIMEOUT_S:g} s")
        time.sleep(0.01)
    was = answer["state"]
    reason = answer.get("fault_reason")
    latched = None if where.state is None else faultlatch.load(where.state)
    if was != "fault" and latched is not None:  # a fault on the way out (the last zero, say)
        reason = latched
    ended = "fault" if was == "fault" or latched is not None else "stopping"
    if args.json:
        print_json({"pid": pid, "state": ended, "previous": was, "fault_reason": reason})
    elif ended == "fault":
        print(f"gpcd (pid {pid}) stopped in fault ({reason}): latched until gpcd reset")
    else:
        print(f"gpcd (pid {pid}) stopped safely from {was}, the motor at zero")
    return EXIT_OK


def arm(args: argparse.Namespace) -> int:
    try:
        answer = _ask(target(args), "arm")
    except NoDaemon as exc:
        raise RuntimeFailure(str(exc)) from None
    return _report_change(args, answer, "armed", "already armed")


def reset(args: argparse.Namespace) -> int:
    """Through the daemon when one runs; otherwise clear the latch on disk for the next start."""
    where = target(args)
    try:
        answer = _ask(where, "reset")
    except NoDaemon as exc:  # not a refusal: permission denied touches nothing on disk
        if where.state is None:
            raise RuntimeFailure(f"{exc}; the fault latch on disk is found through --config "
                                 "(runtime.state_dir)") from None
        cleared = faultlatch.clear(where.state)
        if args.json:
            print_json({"state": "not running", "changed": cleared,
                        "state_dir": str(where.state)})
        elif cleared:
            print(f"fault latch cleared in {where.state}")
        else:
            print(f"no daemon running and no fault latched in {where.state}")
        return EXIT_OK
    return _report_change(args, answer, "fault cleared", "nothing to reset",
                          then=" (gpcd arm to engage again)")


def _report_change(args: argparse.Namespace, answer: dict[str, Any], done: str, already: str,
                   then: str = "") -> int:
    """Print an idempotent command's answer: what it changed, or that nothing needed to; exit 0
    either way (the daemon says ``changed: false`` for a no-op)."""
    changed = answer.get("changed", True)
    if args.json:
        print_json({"state": answer["state"], "changed": changed})
    elif changed:
        print(f"{done}: {answer['state']}{then}")
    else:
        print(f"{already}: {answer['state']}")
    return EXIT_OK
