"""Inclinometer mounting bias from a run's wheel drift (``gpcd calibrate``).

A reading θ1 + b instead of θ1 does not tip the pendulum over: the loop settles where the
*measured* angle and the wheel speed together satisfy the law's steady state, Δu = 0 (eq 13):
K0 θ1_meas + K2 θ̇2 + K3 u = 0. With no load, eq (1)'s body row at rest, I θ̈1 = m̄l g sin θ1 − C2 = 0,
and its wheel row, i2 (θ̈1 + θ̈2) = C2, say that a steady wheel speed needs C2 = u = 0 and therefore
a truly upright body: θ1 = 0, θ1_meas = b, and the wheel turning steadily at θ̇2 = −(K0/K2) b — a
speed, not an acceleration. At the paper's gain (Table 1–2, T = 10 ms) that is 114.0 rad/s per
degree of bias, i.e. ≈ 1090 rpm/°. Inverting it from a measured drift gives b:

    b = −(K2 θ̇2 + K3 u) / K0 − asin(u / (m̄l g)),

the last term correcting for a small residual mean torque (it is zero in a true steady state).
That holds when the estimated θ1 follows the measurement on average (``difference``,
``filtered``). A ``kalman`` estimate does not: its model, told the body is tilted by b yet not
falling, settles on another angle, and the drift per degree is that of the whole loop — found by
simulating the configured loop, noise-free, with a known bias (:func:`simulated_drift_per_degree`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from gpcd.config import Config, DriversConfig
from gpcd.errors import UsageError
from gpcd.gain import gain_for
from gpcd.gpc import Gain
from gpcd.model import PlantModel
from gpcd.tools.runs import read_run


class CalibrationError(UsageError, ValueError):
    """A run that cannot give a bias: too short, not running, not steady."""


@dataclass(frozen=True)
class Calibration:
    """The estimate; angles in degrees, speeds in rad/s, torques in N m, times in s."""

    bias_deg: float
    """θ1 as read minus θ1 as it is."""
    offset_deg: float
    """The inclinometer's ``offset_deg`` that cancels the bias (θ1 = sign × (reading − offset))."""
    wheel_speed_rad_s: float
    mean_torque_nm: float
    drift_rad_s_per_deg: float
    window_s: tuple[float, float]
    rows: int

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["window_s"] = list(self.window_s)
        return d


def drift_per_degree(gain: Gain) -> float:
    """Steady wheel speed [rad/s] per degree of inclinometer bias: −(K0/K2) π/180."""
    k0, _, k2, _ = gain.K
    return -k0 / k2 * math.pi / 180.0


def simulated_drift_per_degree(config: Config, duration_s: float = 20.0) -> float:
    """Steady wheel speed [rad/s] per degree of bias of ``config``'s whole loop, estimator
    included, from a noise-free simulation with a 1° bias (the sensors' lags and rates kept)."""
    from gpcd.tools import simulate

    model = config.sim.sensor_model
    incl = replace(model.inclinometer, noise_deg=0.0, resolution_deg=0.0, bias_deg=1.0)
    sim = replace(config.sim, initial_tilt_deg=0.0, sensors="realistic",
                  sensor_model=replace(model, inclinometer=incl),
                  disturbances=())
    # the rig's own loop, but on the sim drivers: a rig config names serial, counter, … kinds
    run = simulate.run(replace(config, sim=sim, drivers=DriversConfig()), duration_s)
    if run.summary.fault is not None:
        raise CalibrationError(f"the loop does not hold a 1 deg bias: {run.summary.fault}")
    c = run.columns
    late = c["t"] >= duration_s / 2
    return float(np.polyfit(c["t"][late], c["theta2_true"][late] if "theta2_true" in c
                            else c["theta2"][late], 1)[0])


def estimate_bias(gain: Gain, plant: PlantModel, t_s: np.ndarray, theta2_rad: np.ndarray,
                  u_nm: np.ndarray, *, current_offset_deg: float = 0.0, sign: int = 1,
                  drift_rad_s_per_deg: float | None = None) -> Calibration:
    """The bias from a steady stretch of a run: times [s], wheel angles [rad], torques [N m].

    The wheel speed is the least-squares slope of θ2 over the stretch (the encoder's angle, far
    less noisy than a differenced speed); u its mean. ``drift_rad_s_per_deg`` replaces the law's
    −K0/K2 ratio for an estimator whose angle does not follow the measurement (kalman).
    """
    if t_s.size < 10 or t_s[-1] - t_s[0] <= 0.0:
        raise CalibrationError("too few steady rows to calibrate (run longer, or settle less)")
    slope, _ = np.polyfit(t_s - t_s[0], theta2_rad, 1)
    omega = float(slope)
    u = float(np.mean(u_nm))
    ratio = u / (plant.ml * plant.g)
    if abs(ratio) >= 1.0:
        raise CalibrationError(f"mean torque {u:.3f} N m is beyond what gravity can balance")
    if drift_rad_s_per_deg is None:
        k0, _, k2, k3 = gain.K
        measured = -(k2 * omega + k3 * u) / k0
        bias_deg = math.degrees(measured - math.asin(ratio))
        drift = drift_per_degree(gain)
    else:
        bias_deg = omega / drift_rad_s_per_deg
        drift = drift_rad_s_per_deg
    return Calibration(
        bias_deg=bias_deg,
        offset_deg=current_offset_deg + sign * bias_deg,
        wheel_speed_rad_s=omega,
        mean_torque_nm=u,
        drift_rad_s_per_deg=drift,
        window_s=(float(t_s[0]), float(t_s[-1])),
        rows=int(t_s.size),
    )


def steady_rows(columns: dict[str, np.ndarray], settle_s: float) -> np.ndarray:
    """A mask of the rows from ``settle_s`` [s] after the controller started running to the end."""
    running = columns["running"]
    if not np.any(running):
        raise CalibrationError("the run never reached state running")
    t = columns["t"]
    first = t[np.argmax(running)]
    return (t >= first + settle_s) & running


def read_telemetry(path: str | Path) -> dict[str, np.ndarray]:
    """The columns calibration needs from a telemetry CSV (:func:`gpcd.tools.runs.read_run`):
    t [s], theta2 [rad], u [N m] and whether the controller was running (from ``state``)."""
    c = read_run(path, ("state", "t", "theta2", "u"))
    return {"t": c["t"], "theta2": c["theta2"], "u": c["u"], "running": c["state"] == "running"}


def calibrate(config: Config, run: str | Path | None, settle_s: float,
              duration_s: float) -> Calibration:
    """``gpcd calibrate``: the bias of the run at ``run`` (a telemetry CSV), or of ``config``
    simulated for ``duration_s`` [s] when None, from ``settle_s`` [s] after engaging on; the
    offset proposed in the configured inclinometer's convention. A ``kalman`` estimate does not
    follow a biased reading: its drift ratio is the whole loop's
    (:func:`simulated_drift_per_degree`)."""
    from gpcd.safety import RUNNING
    from gpcd.tools import simulate

    if run is None:
        sim = simulate.run(config, duration_s)
        if sim.summary.fault is not None:
            raise CalibrationError(f"the simulated run faulted: {sim.summary.fault}")
        columns = dict(sim.columns)
        columns["running"] = sim.columns["state"] == RUNNING
    else:
        columns = read_telemetry(run)
    mask = steady_rows(columns, settle_s)
    options = config.drivers.inclinometer.options
    drift = simulated_drift_per_degree(config) if config.estimator.kind == "kalman" else None
    return estimate_bias(gain_for(config), config.plant, columns["t"][mask],
                         columns["theta2"][mask], columns["u"][mask],
                         current_offset_deg=float(options.get("offset_deg", 0.0)),
                         sign=int(options.get("sign", 1)), drift_rad_s_per_deg=drift)
