"""The largest initial tilt recovered from rest (issue 11 item 4, the ideal-sensor part), for cgpc
and the clamped gpc, at 0.55 and 1.0 N m, against the static bound asin(τmax / (m̄l g)).

Run from the checkout: ``.venv/bin/python tests/bench/cgpc_recovery.py [--json] [--tol 0.05]``.
Each probe is one ``gpcd simulate --json`` run (10 s) of the config below, ideal sensors, from
rest, safety at its defaults (max_wheel_speed_rad_s 1500 armed); "recovered" is no fault and
final |θ1| ≤ 0.5°. The edge is bisected on [0°, 30°] to ``--tol``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from gpcd.model import PlantParams

LAWS = {
    "cgpc N=100": "controller: {kind: cgpc, horizon: 100, lambda: 40}\n",
    "gpc N=100": "controller: {kind: gpc, horizon: 100, lambda: 40}\n",
    "gpc N=40 (paper)": "controller: {kind: gpc, horizon: 40, lambda: 40}\n",
}
TORQUES_NM = (0.55, 1.0)


def recovered(folder: Path, law: str, torque_nm: float, tilt_deg: float) -> bool:
    path = folder / f"{abs(hash((law, torque_nm, tilt_deg)))}.yaml"
    path.write_text(LAWS[law] + f"motor: {{torque_per_volt: {torque_nm / 10}, voltage_limit: 10}}\n"
                    f"sim: {{initial_tilt_deg: {tilt_deg}, sensors: ideal}}\n")
    r = subprocess.run([sys.executable, "-m", "gpcd", "simulate", "--config", str(path), "--json"],
                       capture_output=True, text=True, timeout=300)
    s = json.loads(r.stdout)
    return s["fault"] is None and abs(s["final_tilt_deg"]) <= 0.5


def edge(folder: Path, law: str, torque_nm: float, tol: float) -> float:
    lo, hi = 0.0, 30.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if recovered(folder, law, torque_nm, mid):
            lo = mid
        else:
            hi = mid
    return lo


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--tol", type=float, default=0.05, help="bisection tolerance [deg]")
    args = p.parse_args()
    plant = PlantParams()
    jobs = [(law, tau) for tau in TORQUES_NM for law in LAWS]
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(max_workers=4) as pool:
        edges = list(pool.map(lambda j: edge(Path(tmp), j[0], j[1], args.tol), jobs))
    rows = []
    for (law, tau), e in zip(jobs, edges):
        bound = math.degrees(math.asin(tau / (plant.ml * plant.g)))
        rows.append({"law": law, "torque_limit_nm": tau, "edge_deg": round(e, 3),
                     "static_bound_deg": round(bound, 3), "share": round(e / bound, 4)})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(f"{r['law']:<18} {r['torque_limit_nm']:.2f} N m: {r['edge_deg']:6.2f} deg of "
                  f"{r['static_bound_deg']:.2f} ({100 * r['share']:.1f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
