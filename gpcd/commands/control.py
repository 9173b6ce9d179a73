"""``gpcd status | stop | arm | reset``: talk to the running daemon over its control socket."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from gpcd import faultlatch, paths
from gpcd.cli import EXIT_FAILURE, EXIT_OK, RuntimeFailure, add_common, config_of, print_json
from gpcd.config import Config
from gpcd.control import NoDaemon, request
from gpcd.pidfile import holder

STOP_TIMEOUT_S = 10.0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("status", help="the daemon's state, timing and sensors")
    add_common(p)
    p.set_defaults(func=status)
    p = sub.add_parser("stop", help="stop the daemon safely; returns once it has exited")
    add_common(p, json_flag=False)
    p.set_defaults(func=stop)
    p = sub.add_parser("arm", help="disarmed -> idle: the controller engages near upright")
    add_common(p, json_flag=False)
    p.set_defaults(func=arm)
    p = sub.add_parser("reset", help="clear a latched fault (the daemon returns to disarmed)")
    add_common(p, json_flag=False)
    p.set_defaults(func=reset)


def _socket(config: Config) -> Path:
    return paths.runtime_dir(config.runtime) / paths.SOCKET_FILE


def _ask(config: Config, cmd: str) -> dict[str, Any]:
    try:
        return request(_socket(config), cmd)
    except (NoDaemon, TimeoutError) as exc:
        raise RuntimeFailure(str(exc)) from None


def status(args: argparse.Namespace) -> int:
    config = config_of(args)
    answer = _ask(config, "status")
    answer.pop("ok", None)
    if args.json:
        print_json(answer)
        return EXIT_OK
    lat = answer["wake_latency_us"]
    print(f"state        {answer['state']}"
          + (f" ({answer['fault_reason']})" if answer.get("fault_reason") else ""))
    theta = answer["theta1_deg"]
    print(f"theta1       {'n/a' if theta is None else f'{theta:+.3f} deg'}")
    print(f"cycles       {answer['cycles']} at {answer['period_s']:g} s, "
          f"{answer['overruns']} overruns, up {answer['uptime_s']:.1f} s")
    print(f"wake latency p50 {lat['p50']} us, p99 {lat['p99']} us, max {lat['max']} us")
    for role, counters in answer["drivers"].items():
        rest = ", ".join(f"{k} {v}" for k, v in counters.items() if k != "kind")
        print(f"{role:<12} {counters['kind']}: {rest}")
    return EXIT_OK


def stop(args: argparse.Namespace) -> int:
    config = config_of(args)
    answer = _ask(config, "stop")
    pid_path = paths.runtime_dir(config.runtime) / paths.PID_FILE
    deadline = time.monotonic() + STOP_TIMEOUT_S
    while holder(pid_path) is not None:
        if time.monotonic() > deadline:
            raise RuntimeFailure(f"gpcd (pid {answer.get('pid')}) did not exit within "
                                 f"{STOP_TIMEOUT_S:g} s")
        time.sleep(0.01)
    print(f"gpcd stopped (pid {answer.get('pid')})")
    return EXIT_OK


def arm(args: argparse.Namespace) -> int:
    answer = _ask(config_of(args), "arm")
    if not answer.get("ok"):
        raise RuntimeFailure(f"arm refused: {answer.get('error')}")
    print(f"armed: {answer['state']}")
    return EXIT_OK


def reset(args: argparse.Namespace) -> int:
    """Through the daemon when one runs; otherwise clear the latch on disk for the next start."""
    config = config_of(args)
    try:
        answer = request(_socket(config), "reset")
    except NoDaemon:
        state = paths.state_dir(config.runtime)
        if faultlatch.clear(state):
            print(f"fault latch cleared in {state}")
            return EXIT_OK
        print(f"no daemon running and no fault latched in {state}")
        return EXIT_FAILURE
    if not answer.get("ok"):
        raise RuntimeFailure(f"reset refused: {answer.get('error')}")
    print(f"fault cleared: {answer['state']} (gpcd arm to engage again)")
    return EXIT_OK
