"""README figure: the wheel's steady drift under a persistent load, and under a sensor bias.

    python -m sim.figures.drift_figure

simulates ``config/paper-5.2-mass.yaml`` (an off-axis mass from 5 s on) and the same rig with a
1° inclinometer bias instead, and writes ``sim/figures/persistent-load.png``: θ1, θ̇2 and u with
the steady state that eq (1) and the gain predict drawn dashed (README: why the wheel drifts).
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from gpcd.config import Config, load
from gpcd.gain import gain_for
from gpcd.tools import simulate

ROOT = Path(__file__).resolve().parents[2]
FIGURES = Path(__file__).resolve().parent


def predicted_load(config: Config) -> tuple[float, float]:
    """(lean θ1 [rad], wheel speed θ̇2 [rad/s]) at the steady state under the config's masses.

    Steady wheel speed needs C2 = 0 (wheel row of eq 1), so gravity alone balances the load
    (body row): (m̄l + Σ m d cos φ) g sin θ1 + Σ m d sin φ g cos θ1 = 0; and Δu = 0 with u = 0
    leaves K0 θ1 + K2 θ̇2 = 0.
    """
    ml = config.plant.ml
    lateral = 0.0
    for d in config.sim.disturbances:
        if d.kind == "mass":
            ml += d.mass_kg * d.distance_m * math.cos(math.radians(d.angle_deg))
            lateral += d.mass_kg * d.distance_m * math.sin(math.radians(d.angle_deg))
    lean = -math.atan2(lateral, ml)
    k = gain_for(config).K
    return lean, -k[0] / k[2] * lean


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mass = load(ROOT / "config" / "paper-5.2-mass.yaml")
    model = mass.sim.sensor_model
    biased = replace(mass, sim=replace(mass.sim, disturbances=(), sensor_model=replace(
        model, inclinometer=replace(model.inclinometer, bias_deg=1.0))))
    k = gain_for(mass).K
    cases = [("added mass 0.2 kg at 0.1 m, 45° (from 5 s)", mass, predicted_load(mass)),
             ("inclinometer bias +1°", biased, (0.0, -k[0] / k[2] * math.radians(1.0)))]
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    for col, (title, config, (lean, speed)) in enumerate(cases):
        c = simulate.run(config, 20.0).columns
        t = c["t"]
        axes[0, col].plot(t, np.degrees(c["theta1_true"]), lw=1, label="θ1 true")
        axes[0, col].axhline(math.degrees(lean), color="r", ls="--", lw=1,
                             label=f"predicted {math.degrees(lean):+.2f}°")
        axes[1, col].plot(t, c["theta2_dot_true"], lw=1, label="θ̇2 true")
        axes[1, col].axhline(speed, color="r", ls="--", lw=1,
                             label=f"predicted {speed:+.0f} rad/s")
        axes[2, col].plot(t, c["u"], lw=0.8, label="u")
        axes[0, col].set_title(title)
        for row, unit in enumerate(("θ1 [deg]", "θ̇2 [rad/s]", "u [N m]")):
            axes[row, col].set_ylabel(unit)
            axes[row, col].legend(fontsize=8, loc="best")
        axes[2, col].set_xlabel("t [s]")
    fig.suptitle("Steady wheel drift: realistic sensors, 30 A drive, GPC (paper)")
    FIGURES.mkdir(exist_ok=True)
    fig.savefig(FIGURES / "persistent-load.png", dpi=110)
    plt.close(fig)
    for title, _, (lean, speed) in cases:
        print(f"{title}: lean {math.degrees(lean):+.3f} deg, wheel {speed:+.1f} rad/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
