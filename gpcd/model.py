"""The inertia-wheel pendulum's model: paper §2.2–§3.1, eqs (1)–(3).

Eq (1), Lagrange: ``[[I + i2, i2], [i2, i2]] q̈ + [−m̄l g sin θ1, 0] = [C1, C2]`` with
``I = m1 l1² + m2 l2² + i1`` and ``m̄l = m1 l1 + m2 l2``; θ2 is the wheel's angle relative to the
body. Subtracting the rows gives ``I θ̈1 = m̄l g sin θ1 + C1 − C2`` and ``θ̈2 = C2/i2 − θ̈1``, which
is where the errata of eq (2) come from (DESIGN.md): the third state is the wheel *velocity*, and
``B_c[2] = (I + i2)/(I i2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy and scipy load with the first model built, not with the config
    import numpy as np


@dataclass(frozen=True)
class PlantParams:
    """Table 1 of the paper: masses [kg], lengths [m], inertias [kg m²], gravity [m/s²]."""

    m1: float = 3.30810
    m2: float = 3.33081
    l1: float = 0.06
    l2: float = 0.044
    i1: float = 0.0314683
    i2: float = 0.0004176
    g: float = 9.81

    @property
    def inertia(self) -> float:
        """I = m1 l1² + m2 l2² + i1 [kg m²], the body's inertia about the pivot (eq 1)."""
        return self.m1 * self.l1**2 + self.m2 * self.l2**2 + self.i1

    @property
    def ml(self) -> float:
        """m̄l = m1 l1 + m2 l2 [kg m] (eq 1)."""
        return self.m1 * self.l1 + self.m2 * self.l2

    @property
    def unstable_pole(self) -> float:
        """√(m̄l g / I) [rad/s], the open-loop unstable pole of eq (2)."""
        return math.sqrt(self.ml * self.g / self.inertia)

    def lumped(self) -> LumpedPlant:
        """The three numbers eq (1) depends on, with g."""
        return LumpedPlant(ml=self.ml, inertia=self.inertia, i2=self.i2, g=self.g)


@dataclass(frozen=True)
class LumpedPlant:
    """The plant as eq (1) sees it: m̄l [kg m], I about the pivot [kg m²], the wheel's i2
    [kg m²] and g [m/s²] — what ``gpcd identify`` finds, with no masses or lengths behind it.
    Defaults: Table 1's."""

    ml: float = PlantParams().ml
    inertia: float = PlantParams().inertia
    i2: float = PlantParams().i2
    g: float = PlantParams().g

    @property
    def unstable_pole(self) -> float:
        """√(m̄l g / I) [rad/s], the open-loop unstable pole of eq (2)."""
        return math.sqrt(self.ml * self.g / self.inertia)


PlantModel = PlantParams | LumpedPlant
"""Either form of the plant: everything downstream reads ``ml``, ``inertia``, ``i2``, ``g``."""


def continuous_model(p: PlantModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq (2), corrected: A_c (3×3), B_c (3×1), C_c (1×3) for x_c = [θ1, θ̇1, θ̇2], u = C2 [N m]."""
    import numpy as np

    inertia = p.inertia
    a = p.ml * p.g / inertia
    a_c = np.array([[0.0, 1.0, 0.0], [a, 0.0, 0.0], [-a, 0.0, 0.0]])
    b_c = np.array([[0.0], [-1.0 / inertia], [(inertia + p.i2) / (inertia * p.i2)]])
    c_c = np.array([[1.0, 0.0, 0.0]])
    return a_c, b_c, c_c


def discretize(a_c: np.ndarray, b_c: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq (3): zero-order hold, A_d = e^{A_c T}, B_d = ∫₀ᵀ e^{A_c τ} dτ B_c.

    Both come from one exponential of the block matrix [[A_c, B_c], [0, 0]] T (Van Loan), which
    is exact for singular A_c, as here.
    """
    import numpy as np
    from scipy.linalg import expm

    n, m = b_c.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a_c
    block[:n, n:] = b_c
    phi = expm(block * period_s)
    return phi[:n, :n], phi[:n, n:]


def discrete_model(p: PlantModel, period_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A_d, B_d, C_d of eq (3) at sampling period ``period_s`` [s]."""
    a_c, b_c, c_c = continuous_model(p)
    a_d, b_d = discretize(a_c, b_c, period_s)
    return a_d, b_d, c_c.copy()
