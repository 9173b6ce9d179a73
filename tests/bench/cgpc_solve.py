"""The constrained GPC's cost in the cycle (issue 11 item 3): solve and whole-step percentiles
from a recovery near the bound (constraints active), per-call allocations, the Hessian's
condition number, and DAQP against OSQP on the same sequence of QPs.

Run from the checkout: ``.venv/bin/python tests/bench/cgpc_solve.py [--json]`` (OSQP optional:
``pip install osqp``; skipped when absent). Each case simulates ``gpcd simulate``'s lockstep run
(ideal sensors, 1 N m, max_wheel_speed_rad_s 1500 armed) with the step and the solver timed by
``time.perf_counter_ns`` wrappers (≈0.2 µs each); "solve" is DAQP's ``update`` + ``solve`` as
the law calls them, "step" the whole ``ControllerStep.step`` (estimator, safety, law, clamp).
Targets: step p99 ≤ 2 ms at 100 Hz, N = 100 and ≤ 0.3 ms at 1 kHz, N = 400, Nu = 10.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import tracemalloc
from typing import Any

import numpy as np

from gpcd.cgpc import plain_hessian
from gpcd.cgpc_law import ConstrainedLaw
from gpcd.config import parse
from gpcd.controller import ControllerStep
from gpcd.model import PlantParams
from gpcd.tools.simulate import run

CASES = (
    {"name": "100 Hz, N = 100", "period_s": 0.01, "horizon": 100, "moves": 100, "tilt": 16.5,
     "wheel_tilt": 8.0},
    {"name": "1 kHz, N = 400, Nu = 10", "period_s": 0.001, "horizon": 400, "moves": 10,
     "tilt": 14.0, "wheel_tilt": 8.0},
)
WHEEL_RAD_S = 400.0
"""The soft wheel-speed bound of the second run of each case (a small DC motor's)."""
TORQUE_NM = 1.0


def config_text(case: dict[str, Any], wheel: float | None, kind: str = "cgpc") -> str:
    limits = "" if wheel is None else f", wheel_speed_rad_s: {wheel}"
    constraints = (f", constraints: {{max_iterations: 1000{limits}}}" if kind == "cgpc" else "")
    tilt = case["tilt"] if wheel is None else case["wheel_tilt"]
    return (f"controller: {{kind: {kind}, period_s: {case['period_s']}, horizon: {case['horizon']}"
            f", control_horizon: {case['moves']}, lambda: 40{constraints}}}\n"
            f"motor: {{torque_per_volt: {TORQUE_NM / 10}, voltage_limit: 10}}\n"
            f"sim: {{initial_tilt_deg: {tilt}, sensors: ideal}}\n")


class TimedModel:
    """DAQP's model with ``update`` + ``solve`` timed as one, and the bounds kept for replay."""

    def __init__(self, model: Any, law: ConstrainedLaw, record: dict[str, list[Any]]) -> None:
        self.model, self.law, self.record = model, law, record
        self.t0 = 0

    def update(self, **kw: Any) -> Any:
        self.t0 = time.perf_counter_ns()
        self.record["x"].append(self.law.x.copy())
        return self.model.update(**kw)

    def solve(self) -> Any:
        out = self.model.solve()
        self.record["solve_ns"].append(time.perf_counter_ns() - self.t0)
        self.record["iterations"].append(out[3]["iterations"])
        return out


def percentiles(ns: list[int]) -> dict[str, float]:
    a = np.array(ns, dtype=float) / 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_us": round(float(np.percentile(a, 50)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1), "max_us": round(float(a.max()), 1)}


def timed_run(case: dict[str, Any], wheel: float | None, duration_s: float,
              kind: str = "cgpc") -> dict[str, Any]:
    """A recovery from the case's tilt; step and solve times, iterations, the states solved."""
    record: dict[str, list[Any]] = {"x": [], "solve_ns": [], "iterations": [], "step_ns": [],
                                    "step_solved_ns": []}
    original_step = ControllerStep.step
    laws: list[ConstrainedLaw] = []

    def step(self: ControllerStep, incl: Any, enc: Any, now_ns: int) -> float:
        law = self.law
        if law is not None and not isinstance(law.model, TimedModel):
            law.model = TimedModel(law.model, law, record)
            laws.append(law)
        before = len(record["solve_ns"])
        t = time.perf_counter_ns()
        u = original_step(self, incl, enc, now_ns)
        dt = time.perf_counter_ns() - t
        record["step_ns"].append(dt)
        if len(record["solve_ns"]) > before:
            record["step_solved_ns"].append(dt)
        return u

    ControllerStep.step = step  # type: ignore[method-assign]
    try:
        summary = run(parse(config_text(case, wheel, kind), "<bench>"), duration_s,
                      keep_columns=False).summary
    finally:
        ControllerStep.step = original_step  # type: ignore[method-assign]
    law = laws[0] if laws else None
    if law is not None:
        law.model = law.model.model  # type: ignore[attr-defined]
    return {"summary": summary, "law": law, "record": record}


def allocations(law: ConstrainedLaw, x: np.ndarray) -> dict[str, int]:
    """Bytes allocated and freed within one call (tracemalloc's peak over the current) and
    kept after it: the unconstrained cycle (no solve) and a solving cycle, and DAQP's
    ``update`` + ``solve`` alone."""
    def measure(fn: Any) -> tuple[int, int]:
        fn()  # warm: first-call caches
        tracemalloc.start()
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        fn()
        current, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return peak - base, current - base

    out: dict[str, int] = {}
    law.reset()
    out["unconstrained_cycle_peak_bytes"], out["unconstrained_cycle_kept_bytes"] = measure(
        lambda: law.delta_u(0.001, 0.0, 0.0, 0.0))

    def solving() -> None:
        law.reset()
        law.delta_u(*x)

    out["solving_cycle_peak_bytes"], out["solving_cycle_kept_bytes"] = measure(solving)
    law.reset()
    law.delta_u(*x)
    out["daqp_update_solve_peak_bytes"], _ = measure(
        lambda: (law.model.update(bupper=law.bu, blower=law.bl), law.model.solve()))
    return out


def osqp_replay(law: ConstrainedLaw, states: list[np.ndarray]) -> dict[str, Any] | None:
    """The same QPs (the states the run solved, in order) through OSQP, set up once, bounds
    updated, warm-started; time and the first move's gap to DAQP's."""
    try:
        import osqp
        import scipy.sparse as sparse
    except ImportError:
        return None
    import daqp

    qp = law.qp
    solver = osqp.OSQP()
    solver.setup(P=sparse.csc_matrix(qp.hessian), q=qp.linear, A=sparse.csc_matrix(qp.matrix),
                 l=qp.lower, u=qp.upper, verbose=False, eps_abs=1e-6, eps_rel=1e-6,
                 polish=True, warm_starting=True, max_iter=20000)
    ref = daqp.Model()
    ref.setup(qp.hessian, qp.linear, qp.matrix, qp.upper, qp.lower)
    times, daqp_times, gaps, iters = [], [], [], []
    for x in states:
        off = qp.offset @ x
        lo, up = qp.lower - off, qp.upper - off
        t = time.perf_counter_ns()
        solver.update(l=lo, u=up)
        res = solver.solve()
        times.append(time.perf_counter_ns() - t)
        iters.append(res.info.iter)
        t = time.perf_counter_ns()
        ref.update(bupper=up, blower=lo)
        z, *_ = ref.solve()
        daqp_times.append(time.perf_counter_ns() - t)
        gaps.append(abs(qp.scale[0] * (res.x[0] - z[0])))
    return {"osqp": percentiles(times), "daqp_same_replay": percentiles(daqp_times),
            "osqp_iterations_p50": float(np.median(iters)),
            "osqp_iterations_max": int(max(iters)),
            "first_move_gap_to_daqp_max_nm": float(max(gaps))}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds per case")
    args = p.parse_args()
    results = []
    for case in CASES:
        gpc = timed_run(case, None, args.duration, "gpc")
        base = {"case": case["name"], "kind": "gpc", "tilt_deg": case["tilt"],
                "step_all_cycles": percentiles(gpc["record"]["step_ns"])}
        results.append(base)
        if not args.json:
            print(f"{case['name']}, gpc from {case['tilt']} deg: step {base['step_all_cycles']}")
        for wheel in (None, WHEEL_RAD_S):
            r = timed_run(case, wheel, args.duration)
            rec, law, s = r["record"], r["law"], r["summary"]
            x_hard = rec["x"][0] if rec["x"] else np.array([math.radians(case["tilt"]), 0, 0, 0])
            qp = law.qp
            cond_plain = float(np.linalg.cond(plain_hessian(
                PlantParams(), case["period_s"], case["horizon"], 40.0, (1.0, 1.0, 1.0),
                case["moves"])))
            out = {
                "case": case["name"], "kind": "cgpc", "wheel_speed_rad_s": wheel,
                "tilt_deg": case["tilt"] if wheel is None else case["wheel_tilt"],
                "recovered": s.fault is None and abs(s.final_tilt_deg) <= 0.5,
                "fault": s.fault, "peak_wheel_speed_rad_s": round(s.peak_wheel_speed_rad_s, 1),
                "rows_x_vars": list(qp.matrix.shape),
                "cond_hessian": float(np.linalg.cond(qp.hessian)),
                "cond_plain_condensed_hessian": cond_plain,
                "solves": len(rec["solve_ns"]), "fallbacks": law.fallbacks,
                "iterations_p50": float(np.median(rec["iterations"])) if rec["iterations"] else 0,
                "iterations_max": int(max(rec["iterations"])) if rec["iterations"] else 0,
                "solve": percentiles(rec["solve_ns"]),
                "step_all_cycles": percentiles(rec["step_ns"]),
                "step_solving_cycles": percentiles(rec["step_solved_ns"]),
                "allocations": allocations(law, x_hard),
                "replay": osqp_replay(law, rec["x"]),
            }
            results.append(out)
            if not args.json:
                print(f"{out['case']}, cgpc, wheel bound {wheel}, from {out['tilt_deg']} deg: "
                      f"recovered {out['recovered']}, {out['solves']} solves, "
                      f"{out['fallbacks']} fallbacks, iterations p50 {out['iterations_p50']} "
                      f"max {out['iterations_max']}")
                print(f"  QP {qp.matrix.shape[0]} rows x {qp.matrix.shape[1]} vars, cond(H) "
                      f"{out['cond_hessian']:.3g} (plain condensed {cond_plain:.3g})")
                print(f"  solve {out['solve']}")
                print(f"  step (all) {out['step_all_cycles']}")
                print(f"  step (solving) {out['step_solving_cycles']}")
                print(f"  allocations {out['allocations']}")
                print(f"  replay {out['replay']}")
    if args.json:
        print(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
