"""The identification excitation of ``controller.excitation``: a pseudo-random binary sequence.

±amplitude [N m], each value held a whole number of control periods. The values are drawn once,
when built, from ``seed`` (one period of :data:`SEQUENCE_LENGTH` values, then it repeats), so the
control cycle only indexes a list: no container, no random draw per cycle.
"""

from __future__ import annotations

from gpcd.config import ExcitationConfig

SEQUENCE_LENGTH = 1 << 16
"""Values per period of the sequence: held 10 ms each, 11 minutes before it repeats."""


class Prbs:
    """The excitation's value for each running cycle, by :meth:`next`."""

    __slots__ = ("values", "hold", "left", "index", "value")

    def __init__(self, cfg: ExcitationConfig, control_period_s: float) -> None:
        import numpy as np

        signs = np.random.default_rng(cfg.seed).integers(0, 2, SEQUENCE_LENGTH) * 2 - 1
        self.values: list[float] = [float(v) * cfg.amplitude_nm for v in signs]
        self.hold = max(1, round(cfg.period_s / control_period_s))
        """Control periods each value is held."""
        self.left = 0
        self.index = 0
        self.value = 0.0

    def reset(self) -> None:
        """Start the sequence again from its first value."""
        self.left = 0
        self.index = 0

    def next(self) -> float:
        """This cycle's excitation [N m]."""
        if self.left == 0:
            i = self.index
            self.value = self.values[i]
            self.index = i + 1 if i + 1 < SEQUENCE_LENGTH else 0
            self.left = self.hold
        self.left -= 1
        return self.value
