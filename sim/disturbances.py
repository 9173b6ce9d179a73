"""Paper §5.2's disturbances as a schedule of events on the plant (``sim.disturbances``).

Pushes (``impulse``) and loads (``constant``) are torques C1 on the body, piecewise constant in
time; an added ``mass`` changes the body from its start on: m̄l gains m d cos φ, I gains m d², and
an off-axis mass (φ ≠ 0) a torque m g d sin φ cos θ1 that does not vanish upright — the paper's
persistent load. The schedule is pure data, built once: sorted event times with the totals in
force after each, so the rig applies an event by copying three numbers (no search, no allocation).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

from gpcd.config import Disturbance


@dataclass(frozen=True)
class Schedule:
    """Event times [ns from the start] and what holds from each on, in parallel tuples.

    ``torque_nm``: the total C1 [N m]; ``inertia`` [kg m²], ``ml`` [kg m] and ``ml_lateral`` [kg m]:
    the totals added to the plant's I and m̄l and its cos θ1 gravity term by masses.
    """

    times_ns: tuple[int, ...] = ()
    torque_nm: tuple[float, ...] = ()
    inertia: tuple[float, ...] = ()
    ml: tuple[float, ...] = ()
    ml_lateral: tuple[float, ...] = ()

    def index(self, t_ns: float) -> int:
        """The event in force at ``t_ns`` [ns from the start]: its index, -1 before the first."""
        return bisect_right(self.times_ns, t_ns) - 1

    def torque_at(self, t_s: float) -> float:
        """The total C1 [N m] at ``t_s`` [s from the start] (a bisection: not for the cycle).
        ``t_s`` is not rounded to a nanosecond: an event starts at its time, not a rounding
        early (a plant time summed from steps falls just short of it)."""
        i = self.index(t_s * 1e9)
        return self.torque_nm[i] if i >= 0 else 0.0


def _ns(t_s: float) -> int:
    return round(t_s * 1e9)


def schedule(disturbances: tuple[Disturbance, ...]) -> Schedule:
    """The event schedule of ``disturbances`` (simultaneous changes merged into one event)."""
    changes: dict[int, list[float]] = {}

    def at(t_ns: int) -> list[float]:
        return changes.setdefault(t_ns, [0.0, 0.0, 0.0, 0.0])

    for d in disturbances:
        start = _ns(d.start_s)
        if d.kind == "impulse":
            at(start)[0] += d.torque_nm
            at(start + max(1, _ns(d.duration_s)))[0] -= d.torque_nm
        elif d.kind == "constant":
            at(start)[0] += d.torque_nm
        else:
            phi = math.radians(d.angle_deg)
            c = at(start)
            c[1] += d.mass_kg * d.distance_m**2
            c[2] += d.mass_kg * d.distance_m * math.cos(phi)
            c[3] += d.mass_kg * d.distance_m * math.sin(phi)
    times = sorted(changes)
    totals = [0.0, 0.0, 0.0, 0.0]
    rows = []
    for t in times:
        totals = [a + b for a, b in zip(totals, changes[t])]
        rows.append(totals)
    return Schedule(tuple(times), *(tuple(r[j] for r in rows) for j in range(4)))


def parse_push(text: str) -> Disturbance:
    """A push of the command line, ``"AT_S:TORQUE_NM"`` or ``"AT_S:TORQUE_NM:DURATION_S"``
    (0.1 s by default): the ``impulse`` entry of ``sim.disturbances``. Raises ValueError."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"a push is AT_S:TORQUE_NM[:DURATION_S], not {text!r}")
    values = [float(p) for p in parts]
    if not all(math.isfinite(v) for v in values) or values[0] < 0 or (
            len(values) == 3 and values[2] <= 0):
        raise ValueError(f"a push needs a time >= 0 and a duration > 0, not {text!r}")
    at_s, torque_nm, duration_s = (*values, 0.1) if len(values) == 2 else values
    return Disturbance("impulse", start_s=at_s, duration_s=duration_s, torque_nm=torque_nm)
