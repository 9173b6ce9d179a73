"""Start-up time of the control commands (issue 8 item 10): each, best of N runs, against a bare
``python -c "import argparse, json"``.

Run from the checkout: ``.venv/bin/python tests/bench/startup.py [--runs 5] [--json]``. Every
command runs on the sim config with its runtime directory in a fresh temporary folder (so no
daemon is found and none is disturbed); ``zero`` also on a CAN rig's config (python-can's
``virtual`` bus, the import a socketcan rig pays too). Exit 1 when a command is more than
``--budget-ms`` (150) slower than the bare interpreter.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIM = "runtime: {{runtime_dir: {run}, state_dir: {state}}}\n"
CAN = SIM + """drivers:
  inclinometer: {{kind: serial, port: /dev/null}}
  encoder: {{kind: counter, path: /dev/null}}
  motor: {{kind: can, interface: virtual, channel: gpcd-bench, node_id: 1,
          torque_constant_nm_per_a: 0.0276}}
"""
COMMANDS = (("--help",), ("status",), ("stop",), ("arm",), ("reset",), ("zero",))


def best_of(argv: list[str], runs: int) -> float:
    """The fastest of ``runs`` wall-clock times of ``argv`` [s]."""
    best = float("inf")
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--budget-ms", type=float, default=150.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="gpcd-bench-") as tmp:
        folder = Path(tmp)
        sim, can = folder / "sim.yaml", folder / "can.yaml"
        dirs = {"run": folder / "run", "state": folder / "state"}
        sim.write_text(SIM.format(**dirs), encoding="utf-8")
        can.write_text(CAN.format(**dirs), encoding="utf-8")
        gpcd = [sys.executable, "-m", "gpcd"]
        bare = best_of([sys.executable, "-c", "import argparse, json"], args.runs)
        rows = {" ".join(c): best_of([*gpcd, *c, "--config", str(sim)] if c[0] != "--help"
                                     else [*gpcd, *c], args.runs) for c in COMMANDS}
        rows["zero (CAN rig)"] = best_of([*gpcd, "zero", "--config", str(can)], args.runs)
    over = {name: (t - bare) * 1e3 for name, t in rows.items()}
    if args.json:
        print(json.dumps({"bare_ms": bare * 1e3, "over_bare_ms": over,
                          "budget_ms": args.budget_ms}, indent=2))
    else:
        print(f"bare python -c 'import argparse, json': {bare * 1e3:6.1f} ms (best of "
              f"{args.runs})")
        for name, extra in over.items():
            print(f"gpcd {name:<16} {rows[name] * 1e3:6.1f} ms  (+{extra:5.1f} ms)")
    return 1 if any(v > args.budget_ms for v in over.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
