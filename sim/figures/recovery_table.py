"""README recovery table: the largest initial tilt recovered from rest, per law, bisected.

    python -m sim.figures.recovery_table [--tol 0.05] [--duration 10] [--workers N] [--json]

For each law of :data:`LAWS` (a config each; a law whose config is missing is skipped, said on
stderr), each sensor kind (ideal, realistic) and each variant of :data:`VARIANTS` that applies to
it, the stable edge of ``initial_tilt_deg`` over [:data:`TILT_RANGE`] is bisected to ``--tol`` at
each torque limit of :data:`TORQUE_LIMITS_NM` — as ``gpcd sweep --edge initial_tilt_deg=0.5:50
--tol 0.05 --y torque_limit_nm=0.55,1.0,2.5`` on the config with the variant's overlay — and
given also as a share of the static bound asin(τ_max / m̄l g). Then the chatter at rest: RMS of
the command u over a rest run (upright, no disturbance) per law, sensor kind and torque limit.
Prints two markdown tables (or ``--json``) and the runtime. Adding a law is one entry of LAWS.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from gpcd.config import parse
from gpcd.tools import simulate
from gpcd.tools.edge import EdgeRow, EdgeSpec, edge_row
from gpcd.tools.sweep import apply, init_worker, static_bound_deg

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Law:
    """A control law of the table: its name, its config file (relative to the checkout) and an
    overlay on it (a nested mapping merged over the file)."""

    name: str
    config: str
    overlay: dict[str, Any] = field(default_factory=dict)


LAWS: tuple[Law, ...] = (
    Law("gpc", "config/sim.yaml"),
    Law("lqr", "config/lqr.yaml"),
    Law("cgpc", "config/cgpc.yaml"),
    Law("cgpc Nu = N", "config/cgpc.yaml", {"controller": {"control_horizon": 100}}),
)
"""The laws compared, in the table's order."""


@dataclass(frozen=True)
class Variant:
    """An overlay on a law's config (a nested mapping merged over it), for the laws of kinds
    ``kinds`` (None: every law)."""

    name: str
    overlay: dict[str, Any]
    kinds: frozenset[str] | None = None


VARIANTS: tuple[Variant, ...] = (
    Variant("as configured", {}),
    Variant("max_wheel_speed_rad_s 450", {"safety": {"max_wheel_speed_rad_s": 450}}),
    Variant("wheel limit 400 rad/s, fault 450",
            {"controller": {"constraints": {"wheel_speed_rad_s": 400}},
             "safety": {"max_wheel_speed_rad_s": 450}}, frozenset({"cgpc"})),
    Variant("wheel limit 1350 rad/s", {"controller": {"constraints": {"wheel_speed_rad_s": 1350}}},
            frozenset({"cgpc"})),
)
"""Each variant of a law: as configured; the safety fault on the wheel speed lowered to 450 rad/s
(every law: a small DC motor runs out near 400); for cgpc, the only law with
``controller.constraints``, its soft wheel-speed bound under that fault (400 rad/s, fault 450)
and under the configured one (1350 rad/s, fault 1500)."""

SENSORS: dict[str, dict[str, Any]] = {
    "ideal": {"sim": {"sensors": "ideal"}},
    "realistic": {"sim": {"sensors": "realistic"}},
}
"""The sensor kinds, as overlays (realistic: the default ``sim.sensor_model``; its drive's
current limit follows each torque limit, as ``gpcd sweep`` sets it)."""

TORQUE_LIMITS_NM = (0.55, 1.0, 2.5)
TILT_RANGE = (0.5, 50.0)
"""The bisection's bracket [deg]: 0.5° recovered by every law; 50° beyond the static bound of
the largest limit (47.6° at 2.5 N m), so recovered by none."""


def merged(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``overlay`` merged in, mapping by mapping (a new dict; neither changed)."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


def law_data(law: Law) -> dict[str, Any]:
    """``law``'s config as a mapping, its overlay merged in."""
    return merged(yaml.safe_load((ROOT / law.config).read_text("utf-8")) or {}, law.overlay)


def config_text(law: Law, sensors: str, variant: Variant) -> str:
    """The YAML text of ``law``'s config with the sensor kind's and the variant's overlays."""
    data = law_data(law)
    return yaml.safe_dump(merged(merged(data, SENSORS[sensors]), variant.overlay),
                          sort_keys=False)


def table_cases(laws: list[Law]) -> list[tuple[Law, str, Variant, str]]:
    """Every (law, sensor kind, variant that applies to the law's kind, config text)."""
    cases = []
    for law in laws:
        kind = (law_data(law).get("controller") or {}).get("kind", "gpc")
        for sensors in SENSORS:
            for variant in VARIANTS:
                if variant.kinds is None or kind in variant.kinds:
                    cases.append((law, sensors, variant, config_text(law, sensors, variant)))
    return cases


def chatter_rms_nm(text: str, source: str, torque_limit_nm: float, duration_s: float) -> float:
    """RMS of u [N m] over a rest run: upright, no disturbance, after its first second."""
    base = apply(parse(text, source), "torque_limit_nm", torque_limit_nm)
    config = replace(base, sim=replace(base.sim, initial_tilt_deg=0.0, disturbances=()))
    c = simulate.run(config, duration_s).columns
    u = c["u"][c["t"] >= 1.0]
    return float(np.sqrt(np.mean(u * u)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tol", type=float, default=0.05, help="bisection tolerance [deg]")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--laws", help="comma-separated law names (default: all of LAWS present)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    start = time.perf_counter()
    wanted = None if args.laws is None else set(args.laws.split(","))
    laws = []
    for law in LAWS:
        if wanted is not None and law.name not in wanted:
            continue
        if not (ROOT / law.config).is_file():
            print(f"recovery_table: {law.name}: no {law.config}, skipped", file=sys.stderr)
            continue
        laws.append(law)
    spec = EdgeSpec("initial_tilt_deg", TILT_RANGE[0], TILT_RANGE[1], args.tol)
    cases = table_cases(laws)
    workers = args.workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=workers, initializer=init_worker,
                             initargs=(os.getpid(),)) as pool:
        edges: dict[tuple[int, int], Future[EdgeRow]] = {
            (ic, iy): pool.submit(edge_row, text, f"{law.config}+{sensors}+{variant.name}",
                                  spec, "torque_limit_nm", args.duration, iy, tau, os.getpid())
            for ic, (law, sensors, variant, text) in enumerate(cases)
            for iy, tau in enumerate(TORQUE_LIMITS_NM)}
        rest_cases = [(law, sensors) for law in laws for sensors in SENSORS]
        chatter = {(il, sensors, iy): pool.submit(
            chatter_rms_nm, config_text(law, sensors, VARIANTS[0]), law.config, tau,
            args.duration)
            for il, (law, sensors) in enumerate(rest_cases)
            for iy, tau in enumerate(TORQUE_LIMITS_NM)}
        done = 0
        for future in list(edges.values()) + list(chatter.values()):
            future.result()
            done += 1
            print(f"\rrecovery_table: {done}/{len(edges) + len(chatter)}", end="",
                  file=sys.stderr)
        print(file=sys.stderr)
    bounds = [static_bound_deg(apply(parse("{}", "t"), "torque_limit_nm", tau))
              for tau in TORQUE_LIMITS_NM]
    rows = []
    for ic, (law, sensors, variant, _) in enumerate(cases):
        cells = []
        for iy, bound in enumerate(bounds):
            r = edges[(ic, iy)].result()
            # recovered: the largest tilt simulated stable (the bisection's lo), not the
            # midpoint of its last bracket, which was never run
            recovered = None if r.edge is None else r.lo
            cells.append({"torque_limit_nm": TORQUE_LIMITS_NM[iy], "recovered_deg": recovered,
                          "edge_deg": r.edge, "lo_deg": r.lo, "hi_deg": r.hi,
                          "evaluations": r.evaluations, "bracket": r.bracket,
                          "fault_beyond": r.hi_fault,
                          "percent_of_bound": None if recovered is None else
                          100.0 * recovered / bound})
        rows.append({"law": law.name, "sensors": sensors, "variant": variant.name,
                     "cells": cells})
    rest = [{"law": law.name, "sensors": sensors,
             "rms_u_nm": [chatter[(il, sensors, iy)].result()
                          for iy in range(len(TORQUE_LIMITS_NM))]}
            for il, (law, sensors) in enumerate(rest_cases)]
    runtime = time.perf_counter() - start
    if args.json:
        print(json.dumps({"torque_limits_nm": TORQUE_LIMITS_NM, "static_bound_deg": bounds,
                          "tol_deg": args.tol, "duration_s": args.duration, "edges": rows,
                          "chatter_at_rest": rest, "runtime_s": runtime}, indent=2))
        return 0
    print(table(rows, rest, bounds, args))
    print(f"\n{len(edges)} edges bisected, {len(chatter)} rest runs, {runtime:.0f} s on "
          f"{workers} workers")
    return 0


def table(rows: list[dict[str, Any]], rest: list[dict[str, Any]], bounds: list[float],
          args: argparse.Namespace) -> str:
    """The two markdown tables."""
    head = " | ".join(f"{tau:g} N·m (bound {b:.2f}°)" for tau, b in zip(TORQUE_LIMITS_NM, bounds))
    lines = [f"Largest initial tilt recovered from rest (the largest run stable, the edge within "
             f"{args.tol:g}° above it; {args.duration:g} s runs; % of the static bound "
             f"asin(τ_max / m̄l g)):", "",
             f"| law | sensors | variant | {head} |",
             "|---|---|---|" + "---|" * len(bounds)]
    for row in rows:
        cells = []
        for c in row["cells"]:
            if c["recovered_deg"] is None:
                cells.append(f"none ({c['bracket']})")
            else:
                cells.append(f"{c['recovered_deg']:.2f}° ({c['percent_of_bound']:.1f} %)")
        lines.append(f"| {row['law']} | {row['sensors']} | {row['variant']} | "
                     + " | ".join(cells) + " |")
    lines += ["", "Chatter at rest: RMS u [N·m] over a rest run (upright, after 1 s):", "",
              "| law | sensors | " + " | ".join(f"{tau:g} N·m" for tau in TORQUE_LIMITS_NM)
              + " |", "|---|---|" + "---|" * len(bounds)]
    for r in rest:
        lines.append(f"| {r['law']} | {r['sensors']} | "
                     + " | ".join(_rms(v) for v in r["rms_u_nm"]) + " |")
    return "\n".join(lines)


def _rms(value: float) -> str:
    return "0" if value == 0.0 else f"{value:.3g}" if value >= 1e-4 else f"{value:.1e}"


if __name__ == "__main__":
    sys.exit(main())
