"""``plant`` (and ``sim.plant``): Table 1's values (:class:`gpcd.model.PlantParams`) or the three
lumped numbers eq (1) depends on (:class:`gpcd.model.LumpedPlant`), never both, each within
physical bounds."""

from __future__ import annotations

from gpcd.configreader import Section
from gpcd.model import LumpedPlant, PlantModel, PlantParams

PLANT_BOUNDS = {"m1": (1e-3, 1e3), "m2": (1e-3, 1e3), "l1": (1e-4, 10.0), "l2": (1e-4, 10.0),
                "i1": (1e-8, 1e3), "i2": (1e-8, 1e3), "g": (0.1, 100.0)}
"""Bounds of Table 1's values [kg, m, kg m², m/s²]: from a gram, a tenth of a millimetre and a
wheel of 10 g at 1 mm to a tonne on a 10 m mast, under a gravity from 0.1 to 100 m/s²
(the Moon: 1.62, Jupiter: 24.8)."""

LUMPED_KEYS = {"mass_length": "ml", "inertia": "inertia", "wheel_inertia": "i2"}
"""The lumped keys and the :class:`LumpedPlant` field each sets."""

LUMPED_BOUNDS = {"mass_length": (1e-7, 1e5), "inertia": (1e-8, 1e6), "wheel_inertia": (1e-8, 1e3)}
"""Bounds of m̄l [kg m], I [kg m²] and i2 [kg m²]: what :data:`PLANT_BOUNDS` allow, rounded out."""

TABLE1_KEYS = ("m1", "m2", "l1", "l2", "i1", "i2")


def read_plant(s: Section) -> PlantModel:
    """The ``plant`` section: Table 1's keys (an absent one keeps Table 1's value) or the lumped
    ``mass_length``, ``inertia``, ``wheel_inertia`` (an absent one keeps Table 1's lumped value),
    with ``g`` in either; a Table 1 key beside a lumped one is refused, by name."""
    lumped = [name for name in LUMPED_KEYS if s.has(name)]
    if not lumped:
        d = PlantParams()
        return PlantParams(**{name: s.number(name, getattr(d, name), minval=low, maxval=high)
                              for name, (low, high) in PLANT_BOUNDS.items()})
    for name in TABLE1_KEYS:
        if s.has(name):
            raise s.error(name, f"Table 1's keys and the lumped ones ({', '.join(LUMPED_KEYS)}) "
                          f"do not mix: give one form (here {s.key(lumped[0])} is lumped)")
    dl = LumpedPlant()
    low, high = PLANT_BOUNDS["g"]
    values = {field: s.number(name, getattr(dl, field), minval=LUMPED_BOUNDS[name][0],
                              maxval=LUMPED_BOUNDS[name][1])
              for name, field in LUMPED_KEYS.items()}
    return LumpedPlant(g=s.number("g", dl.g, minval=low, maxval=high), **values)
