"""The plant of the rig at hand from its own telemetry (``gpcd identify``): m̄l, I and i2 of eq (1).

Eq (1) depends on three lumped numbers only (with g): ``I θ̈1 = m̄l g sin θ1 − C2`` and
``i2 (θ̈1 + θ̈2) = C2``. They are fitted by prediction error on short windows (multiple shooting
without continuity): every window of :data:`WINDOW_S` of consecutive usable rows starts from its
own free state (θ1, θ̇1, θ2, θ̇2), is integrated on eq (1) with the *recorded* command held over
each period (a zero-order hold, as the drive does), and its θ1 and θ2 are compared with the
recorded ones. A window is short next to the open-loop divergence (the unstable pole, ≈ 8 rad/s
here, grows e^{8 × 0.3} ≈ 11 times over one), so the fit neither diverges nor needs the
controller: closed-loop data are fine, the command being a known input.

The recorded θ1 is the inclinometer's, which lags (filter, latency, sampling): the model's θ1 is
compared at t − τ, τ ∈ [0, 3T] fitted too, with a constant reading offset b (a mounting bias). The
residuals of each angle are weighted by that angle's own residual spread (two passes), and the
95 % intervals come from the Jacobian at the solution (scipy's ``least_squares``), the covariance
being the inverse of JᵀJ on the weighted residuals, its 3×3 block of the parameters.

Rows used: state ``running``, |u| below the torque clamp (a clamped command is not what the wheel
received when the drive limits lower), consecutive cycles. The ``*_true`` columns of a simulated
run are never read. A run that leaves a parameter undetermined (at rest, say), or that the
fitted model does not explain (θ1's fit below :data:`MIN_FIT_PERCENT`: a torque that is not the
one commanded, a contact), is refused with what to record instead (:class:`IdentifyError`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpcd.config import Config
from gpcd.errors import UsageError
from gpcd.model import LumpedPlant
from gpcd.tools.runs import read_run

WINDOW_S = 0.3
"""Length of one prediction window [s]."""
MAX_LAG_PERIODS = 3
"""The inclinometer's lag τ is fitted within [0, this many periods]; θ1 is compared only from this
many rows into each window."""
SUBSTEPS = 4
"""RK4 steps per control period in the windows' integration."""
MIN_FIT_PERCENT = 90.0
"""Predictions explaining less of θ1's variance than this are not eq (1) at work: refused."""
MAX_CI_FRACTION = 0.10
"""A 95 % interval wider than ±10 % of its parameter means the run did not determine it: refused."""
CLAMP_MARGIN = 1e-6
"""|u| ≥ (1 − this) × the torque limit counts as clamped."""
REQUIRED = ("t", "theta1", "theta2", "theta2_dot", "u", "state")
NAMES = ("mass_length", "inertia", "wheel_inertia")


class IdentifyError(UsageError, ValueError):
    """Runs that cannot give the plant: too few usable rows, too little excitation, no period."""


@dataclass(frozen=True)
class Identified:
    """The fitted plant, each parameter's 95 % interval [lo, hi], the percentage of θ1's and
    θ̇2's variance the windows' predictions explain, the rows used, and the fitted lag τ [s] and
    reading offset b [rad] of θ1."""

    plant: LumpedPlant
    ci95: dict[str, tuple[float, float]]
    fit_percent: dict[str, float]
    samples: int
    lag_s: float
    offset_rad: float

    def to_json(self) -> dict[str, Any]:
        p = self.plant
        return {"plant": {"mass_length": p.ml, "inertia": p.inertia, "wheel_inertia": p.i2},
                "ci95": {k: list(v) for k, v in self.ci95.items()},
                "fit_percent": self.fit_percent, "samples": self.samples,
                "lag_s": self.lag_s, "offset_rad": self.offset_rad}


@dataclass
class _Windows:
    """Rows cut into windows of ``length`` periods: arrays of shape (windows, length + 1), the
    command (windows, length); ``period_s`` [s]."""

    theta1: np.ndarray
    theta2: np.ndarray
    theta2_dot: np.ndarray
    u: np.ndarray
    period_s: float

    @property
    def count(self) -> int:
        return int(self.theta1.shape[0])

    @property
    def length(self) -> int:
        return int(self.u.shape[1])


def _period(t: np.ndarray, path: str) -> float:
    if t.size < 2:
        raise IdentifyError(f"{path}: fewer than two rows")
    period = float(np.median(np.diff(t)))
    if not period > 0:
        raise IdentifyError(f"{path}: no control period in column t")
    return period


def _windows(paths: Sequence[str | Path], torque_limit_nm: float) -> _Windows:
    """Usable rows of every run, cut into windows of :data:`WINDOW_S`."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("theta1", "theta2", "theta2_dot", "u")}
    period_s: float | None = None
    for path in paths:
        cols = read_run(path, REQUIRED)
        t = cols["t"]
        period = _period(t, str(path))
        if period_s is None:
            period_s = period
        elif abs(period - period_s) > 1e-6 * period_s:
            raise IdentifyError(f"{path}: its period ({period:g} s) is not the first run's "
                                f"({period_s:g} s)")
        usable = ((cols["state"] == "running")
                  & (np.abs(cols["u"]) < (1.0 - CLAMP_MARGIN) * torque_limit_nm)
                  & np.isfinite(cols["theta1"]) & np.isfinite(cols["theta2"])
                  & np.isfinite(cols["u"]))
        steps = np.diff(cols["cycle"]) if "cycle" in cols else np.ones(t.size - 1)
        joined = np.concatenate([[False], (steps == 1) & (np.abs(np.diff(t) - period)
                                                          < 0.25 * period)])
        length = max(2 * MAX_LAG_PERIODS, round(WINDOW_S / period))
        start, n = 0, t.size
        while start < n:
            # a window: rows start … start + length, every one usable and each one cycle on
            end = start + length
            if end < n and usable[start:end + 1].all() and joined[start + 1:end + 1].all():
                for k in ("theta1", "theta2", "theta2_dot"):
                    parts[k].append(cols[k][start:end + 1])
                parts["u"].append(cols["u"][start:end])
                start = end
            else:
                start += 1
    if period_s is None or len(parts["u"]) < 3:
        raise IdentifyError(
            "too few usable rows: need at least three windows of "
            f"{WINDOW_S:g} s running with the command below the torque clamp; "
            "record 30 s running with controller.excitation on")
    return _Windows(np.array(parts["theta1"]), np.array(parts["theta2"]),
                    np.array(parts["theta2_dot"]), np.array(parts["u"]), period_s)


def _predict(p: np.ndarray, x0: np.ndarray, w: _Windows, g: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ1, θ̇1 and θ2 of every window (windows, length + 1) from its initial state ``x0``
    (windows, 4) under eq (1) with m̄l, I, i2 = ``p`` and the recorded command held.

    The body (θ1, θ̇1) by RK4 in :data:`SUBSTEPS` steps a period; the wheel's absolute angle
    φ = θ1 + θ2 exactly, since i2 φ̈ = C2 is constant over a period."""
    ml, inertia, i2 = p
    period = w.period_s
    h = period / SUBSTEPS
    gain = ml * g / inertia
    th1, w1, phi, wphi = x0[:, 0], x0[:, 1], x0[:, 0] + x0[:, 2], x0[:, 1] + x0[:, 3]
    n = w.length
    out1 = np.empty((w.count, n + 1))
    outw = np.empty((w.count, n + 1))
    out2 = np.empty((w.count, n + 1))
    out1[:, 0], outw[:, 0], out2[:, 0] = th1, w1, x0[:, 2]
    for k in range(n):
        uk = w.u[:, k]
        b = uk / inertia
        for _ in range(SUBSTEPS):
            a1 = gain * np.sin(th1) - b
            a2 = gain * np.sin(th1 + 0.5 * h * w1) - b
            a3 = gain * np.sin(th1 + 0.5 * h * w1 + 0.25 * h * h * a1) - b
            a4 = gain * np.sin(th1 + h * w1 + 0.5 * h * h * a2) - b
            th1 = th1 + h * w1 + h * h / 6.0 * (a1 + a2 + a3)
            w1 = w1 + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        acc = uk / i2
        phi = phi + period * wphi + 0.5 * period * period * acc
        wphi = wphi + period * acc
        out1[:, k + 1], outw[:, k + 1], out2[:, k + 1] = th1, w1, phi - th1
    return out1, outw, out2


def _lagged(th1: np.ndarray, w1: np.ndarray, lag: float) -> np.ndarray:
    """θ1 at rows :data:`MAX_LAG_PERIODS` … of each window, ``lag`` periods earlier: the cubic
    Hermite interpolant of θ1 and θ̇1 (``w1`` here in rad per period)."""
    n = th1.shape[1] - 1
    q = np.arange(MAX_LAG_PERIODS, n + 1) - lag
    i = np.clip(np.floor(q).astype(int), 0, n - 1)
    s = q - i
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * th1[:, i] + (s3 - 2 * s2 + s) * w1[:, i]
            + (-2 * s3 + 3 * s2) * th1[:, i + 1] + (s3 - s2) * w1[:, i + 1])


class _Problem:
    """The residual function over z = [log(m̄l/m̄l₀), log(I/I₀), log(i2/i2₀), τ/T, b, x0…]."""

    def __init__(self, w: _Windows, start: LumpedPlant) -> None:
        self.w = w
        self.g = start.g
        self.p0 = np.array([start.ml, start.inertia, start.i2])
        self.sigma = np.array([1e-3, 1e-3])
        """The residual spread of θ1 and θ2 [rad] the residuals are divided by."""

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray]:
        return self.p0 * np.exp(z[:3]), float(z[3]), float(z[4]), z[5:].reshape(-1, 4)

    def parts(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """θ1 (lagged, with offset) and θ2 predicted, and their recorded counterparts."""
        p, lag, offset, x0 = self.unpack(z)
        th1, w1, th2 = _predict(p, x0, self.w, self.g)
        y1 = _lagged(th1, w1 * self.w.period_s, lag) + offset
        return y1, th2, self.w.theta1[:, MAX_LAG_PERIODS:], self.w.theta2

    def residuals(self, z: np.ndarray) -> np.ndarray:
        y1, y2, m1, m2 = self.parts(z)
        return np.concatenate([((y1 - m1) / self.sigma[0]).ravel(),
                               ((y2 - m2) / self.sigma[1]).ravel()])

    def sparsity(self) -> Any:
        """Which residual depends on which unknown: the first five on all, a window's state on
        its own rows only."""
        from scipy.sparse import lil_matrix

        w = self.w
        n1 = w.length + 1 - MAX_LAG_PERIODS
        n2 = w.length + 1
        rows = w.count * (n1 + n2)
        s = lil_matrix((rows, 5 + 4 * w.count), dtype=int)
        s[:, :5] = 1
        for j in range(w.count):
            cols = slice(5 + 4 * j, 9 + 4 * j)
            s[j * n1:(j + 1) * n1, cols] = 1
            s[w.count * n1 + j * n2:w.count * n1 + (j + 1) * n2, cols] = 1
        return s.tocsr()

    def start(self) -> np.ndarray:
        """z at the design plant, no lag or offset, each window from its recorded first rows."""
        w = self.w
        t = w.period_s
        x0 = np.stack([w.theta1[:, 0], (w.theta1[:, 1] - w.theta1[:, 0]) / t, w.theta2[:, 0],
                       w.theta2_dot[:, 1]], axis=1)
        return np.concatenate([[0.0, 0.0, 0.0, 0.5, 0.0], x0.ravel()])


def _fit_percent(measured: np.ndarray, predicted: np.ndarray) -> float:
    spread = float(np.sum((measured - measured.mean()) ** 2))
    if spread == 0.0:
        return 0.0
    return 100.0 * (1.0 - float(np.sum((measured - predicted) ** 2)) / spread)


def identify(paths: Sequence[str | Path], config: Config) -> Identified:
    """m̄l, I, i2 of the rig that recorded ``paths``, starting from ``config``'s plant; the torque
    clamp is ``config``'s motor limit. Raises :class:`IdentifyError` when the runs cannot tell."""
    from scipy.optimize import least_squares

    if config.estimator.kind == "kalman":
        # its theta columns are the filter's estimate on the design plant, not the sensors'
        raise IdentifyError("estimator.kind: kalman records estimated angles, not measured ones: "
                            "record the identification run with estimator.kind difference or "
                            "filtered")
    w = _windows(paths, config.motor.torque_limit_nm)
    start = config.plant
    problem = _Problem(w, LumpedPlant(start.ml, start.inertia, start.i2, start.g))
    z = problem.start()
    n = z.size
    lower = np.full(n, -np.inf)
    upper = np.full(n, np.inf)
    lower[:3], upper[:3] = -3.0, 3.0  # within a factor e³ ≈ 20 of the design values
    lower[3], upper[3] = 0.0, float(MAX_LAG_PERIODS)
    z = np.clip(z, lower + 1e-9, upper - 1e-9)
    sparsity = problem.sparsity()
    result = None
    for _ in range(2):  # the second pass weights each angle by its own residual spread
        try:
            result = least_squares(problem.residuals, z, jac_sparsity=sparsity,
                                   bounds=(lower, upper), x_scale="jac", method="trf",
                                   tr_solver="lsmr", xtol=1e-10, ftol=1e-10, max_nfev=200)
        except (ValueError, np.linalg.LinAlgError) as exc:  # values no rig records (1e300 rad)
            raise IdentifyError(f"the runs cannot be fitted: {exc}") from None
        z = result.x
        y1, y2, m1, m2 = problem.parts(z)
        problem.sigma = np.maximum([float(np.std(y1 - m1)), float(np.std(y2 - m2))], 1e-9)
    assert result is not None
    r = problem.residuals(z)
    jac = np.asarray(result.jac.todense()) if hasattr(result.jac, "todense") else result.jac
    dof = max(1, r.size - n)
    scale = float(r @ r) / dof
    half = _half_widths(jac, scale)
    p, lag, offset, x0 = problem.unpack(z)
    th1, w1, th2 = _predict(p, x0, w, problem.g)
    y1 = _lagged(th1, w1 * w.period_s, lag) + offset
    wheel_rate = np.diff(th2, axis=1) / w.period_s
    fit = {"theta1": _fit_percent(w.theta1[:, MAX_LAG_PERIODS:], y1),
           "theta2_dot": _fit_percent(w.theta2_dot[:, 1:], wheel_rate)}
    mismatch = (f"the model explains only {fit['theta1']:.0f} % of theta1's variance (at least "
                f"{MIN_FIT_PERCENT:g} % is taken): the torque applied may not be the one "
                "commanded (a drive limiting below motor's torque limit?), or a load or contact "
                "acts on the body")
    if not (np.isfinite(half).all() and (half <= MAX_CI_FRACTION).all()):
        widths = ", ".join(f"{name} ±{100 * h:.2g} %" if np.isfinite(h) and h < 10
                           else f"{name} ±inf" for name, h in zip(NAMES, half))
        poor = fit["theta1"] < MIN_FIT_PERCENT and np.isfinite(half).all()
        also = f"; {mismatch}" if poor else ""
        raise IdentifyError(
            f"too little excitation: the runs do not determine the plant ({widths} at 95 %, "
            f"at most ±{100 * MAX_CI_FRACTION:g} % is taken){also}; record at least 30 s "
            "running with controller.excitation: {kind: prbs, amplitude_nm: "
            f"{0.05 * config.motor.torque_limit_nm:.3g}}} (5 % of the torque limit) and "
            "identify that run")
    if fit["theta1"] < MIN_FIT_PERCENT:
        raise IdentifyError(f"{mismatch}; record again with the command below the drive's "
                            "limit and nothing touching the body")
    if lag > MAX_LAG_PERIODS - 0.01:  # the lag sits on its bound: the fit could not model it
        raise IdentifyError(f"the inclinometer's lag reached the fit's bound of {MAX_LAG_PERIODS} "
                            f"periods ({1e3 * MAX_LAG_PERIODS * w.period_s:.3g} ms): identify "
                            "from a run at a longer controller.period_s (10 ms takes up to 30 ms)")
    ci = {name: (float(v * math.exp(-1.96 * s)), float(v * math.exp(1.96 * s)))
          for name, v, s in zip(NAMES, p, half / 1.96)}
    plant = LumpedPlant(ml=float(p[0]), inertia=float(p[1]), i2=float(p[2]), g=problem.g)
    return Identified(plant, ci, fit, int(w.u.size), lag * w.period_s, offset)


def _half_widths(jac: np.ndarray, scale: float) -> np.ndarray:
    """1.96 σ of log m̄l, log I, log i2 (≈ the relative 95 % half-widths), inf where JᵀJ is
    singular. The covariance is ``scale`` (JᵀJ)⁻¹, its first three diagonal entries."""
    jtj = jac.T @ jac
    d = np.sqrt(np.diag(jtj))
    if not (d[:3] > 0).all():
        return np.full(3, np.inf)
    d[d == 0] = 1.0
    normed = jtj / np.outer(d, d)
    if np.linalg.cond(normed) > 1e14:
        return np.full(3, np.inf)
    cov = np.linalg.inv(normed) / np.outer(d, d) * scale
    var = np.diag(cov)[:3]
    return np.where(var > 0, 1.96 * np.sqrt(np.abs(var)), np.inf)


def identified_config(source_yaml: Any, plant: LumpedPlant) -> dict[str, Any]:
    """The config document ``source_yaml`` (a mapping, or None for an empty one) with its
    ``plant`` replaced by ``plant``'s lumped keys."""
    doc = dict(source_yaml) if isinstance(source_yaml, dict) else {}
    doc["plant"] = {"mass_length": plant.ml, "inertia": plant.inertia,
                    "wheel_inertia": plant.i2, "g": plant.g}
    return doc
