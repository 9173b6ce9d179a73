"""``plant``: Table 1's values (:class:`gpcd.model.PlantParams`), each within physical bounds."""

from __future__ import annotations

from gpcd.configreader import Section
from gpcd.model import PlantParams

PLANT_BOUNDS = {"m1": (1e-3, 1e3), "m2": (1e-3, 1e3), "l1": (1e-4, 10.0), "l2": (1e-4, 10.0),
                "i1": (1e-8, 1e3), "i2": (1e-8, 1e3), "g": (0.1, 100.0)}
"""Bounds of Table 1's values [kg, m, kg m², m/s²]: from a gram, a tenth of a millimetre and a
wheel of 10 g at 1 mm to a tonne on a 10 m mast, under a gravity from 0.1 to 100 m/s²
(the Moon: 1.62, Jupiter: 24.8)."""


def read_plant(s: Section) -> PlantParams:
    """The ``plant`` section; an absent key keeps Table 1's value."""
    d = PlantParams()
    return PlantParams(**{name: s.number(name, getattr(d, name), minval=low, maxval=high)
                          for name, (low, high) in PLANT_BOUNDS.items()})
