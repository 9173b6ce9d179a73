"""``gpcd gain [--json]``: the gain K of eq (13) and its closed-loop spectral radius."""

from __future__ import annotations

import argparse

from gpcd.cli import add_common, config_of, print_json
from gpcd.errors import EXIT_OK
from gpcd.gain import gain_for
from gpcd.gpc import STATE_NAMES


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("gain", help="print the GPC gain K of eq (13)")
    add_common(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    config = config_of(args)
    gain = gain_for(config)
    if args.json:
        print_json({"K": list(gain.K), "state": list(STATE_NAMES), "period_s": gain.period_s,
                    "horizon": gain.horizon, "lambda": gain.lambda_,
                    "closed_loop_spectral_radius": gain.spectral_radius})
        return EXIT_OK
    kind = config.controller.kind
    horizon = ("infinite horizon" if kind == "lqr" else f"N = {gain.horizon}"
               + (f", Nu = {gain.control_horizon}" if gain.control_horizon != gain.horizon else ""))
    print(f"{kind.upper()} gain, T = {gain.period_s:g} s, {horizon}, lambda = {gain.lambda_:g}")
    print("  Delta u = -K x,  x = [theta1 rad, theta1_dot rad/s, theta2_dot rad/s, u(k-1) N m]")
    for name, k in zip(STATE_NAMES, gain.K):
        print(f"  K[{name:<10}] = {k:+.6e}")
    print(f"  closed-loop spectral radius {gain.spectral_radius:.6f}")
    return EXIT_OK
