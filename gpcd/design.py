"""The gain the configured controller runs with: ``controller.kind`` → its design function."""

from __future__ import annotations

from gpcd.config import Config
from gpcd.gpc import Gain, compute_gain


def gain_for(config: Config) -> Gain:
    """The gain of ``config``'s controller on the nominal plant (never the sim's perturbed one)."""
    c = config.controller
    return compute_gain(config.plant, c.period_s, c.horizon, c.lambda_, c.terminal_weight)
