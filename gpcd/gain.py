"""The gain the configured controller runs with: ``controller.kind`` → its design function."""

from __future__ import annotations

from gpcd.config import Config
from gpcd.configreader import ConfigError
from gpcd.gpc import Gain, UnstableGainError, compute_gain
from gpcd.lqr import compute_lqr_gain


class GainRefused(ConfigError):
    """The configured controller has no stabilising gain: bad input, named by file and key."""


def gain_for(config: Config) -> Gain:
    """The gain of ``config``'s controller on the nominal plant (never the sim's perturbed one).

    ``gpc`` and ``cgpc``: eq (13) at the configured horizons N and Nu (for cgpc, the law the QP
    reduces to with no active constraint, and its fallback); ``lqr``: the infinite-horizon baseline
    (:mod:`gpcd.lqr`), whose :attr:`Gain.horizon` is 0. A gain whose closed loop is not stable is
    refused as :class:`GainRefused`, a :class:`ConfigError` naming the config file.
    """
    c = config.controller
    if c.kind != "lqr" and c.moves > c.horizon:  # a config changed after reading (a sweep's N)
        raise GainRefused(config.source, "controller.control_horizon",
                          f"{c.moves} moves exceed the horizon {c.horizon}")
    try:
        if c.kind == "lqr":
            return compute_lqr_gain(config.plant, c.period_s, c.lambda_, c.terminal_weight)
        return compute_gain(config.plant, c.period_s, c.horizon, c.lambda_, c.terminal_weight,
                            c.moves)
    except UnstableGainError as exc:
        # The config chose the gain: name its file and key, as for any other bad value.
        key = "controller" if c.kind == "lqr" else "controller.horizon"
        raise GainRefused(config.source, key, str(exc)) from None
