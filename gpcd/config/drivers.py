"""``drivers``: each role's ``kind`` and options, and whether sim and real drivers may mix.

Whether a kind exists, and what its options mean, is the driver registry's to say
(:mod:`drivers.registry`), so the config does not import the drivers: the options are checked when
the registry builds them, and the kinds here only when the caller passes the registry's answer as
a :data:`DriverKinds` (the command line does: :func:`gpcd.cli.config_of`), before the other
checks, so a typo is named as one, not as a mix of sim and real drivers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from gpcd.configreader import Section

ROLES = ("inclinometer", "encoder", "motor")

DriverKinds = Callable[[str, str], Sequence[str]]
"""(role, kind) → the kinds to name for the role, among them ``kind`` if it is one."""


@dataclass(frozen=True)
class DriverSpec:
    """One role's driver: its ``kind`` and the remaining keys, checked by the driver itself;
    ``key`` is the role's dotted name (``drivers.motor``) for its errors."""

    kind: str
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    key: str = ""


@dataclass(frozen=True)
class DriversConfig:
    inclinometer: DriverSpec = DriverSpec("sim", key="drivers.inclinometer")
    encoder: DriverSpec = DriverSpec("sim", key="drivers.encoder")
    motor: DriverSpec = DriverSpec("sim", key="drivers.motor")
    allow_mixed: bool = False

    def spec(self, role: str) -> DriverSpec:
        spec: DriverSpec = getattr(self, role)
        return spec

    def without_motor(self) -> DriversConfig:
        """The same drivers with the motor replaced by ``none``: a dry run, or sensors only."""
        return dataclasses.replace(self, motor=DriverSpec("none", key=self.motor.key))

    @property
    def all_sim(self) -> bool:
        return all(self.spec(r).kind in ("sim", "none") for r in ROLES)


def _driver(s: Section, role: str, kinds: DriverKinds | None) -> DriverSpec:
    kind = s.string("kind", "sim")
    if kinds is not None:
        s.choice("kind", kind, kinds(role, kind))
    options = {k: v for k, v in s.data.items() if k != "kind"}
    return DriverSpec(kind, MappingProxyType(options), s.prefix)


def read_drivers(s: Section, kinds: DriverKinds | None) -> DriversConfig:
    """The ``drivers`` section, each kind one of ``kinds`` when given; sim drivers beside real
    ones are refused unless ``allow_mixed`` (a ``none`` motor, the dry run, mixes with either)."""
    cfg = DriversConfig(**{role: _driver(s.section(role), role, kinds) for role in ROLES},
                        allow_mixed=s.boolean("allow_mixed", False))
    sims = [r for r in ROLES if cfg.spec(r).kind == "sim"]
    if sims and len(sims) < len(ROLES) and not cfg.allow_mixed:
        real = [r for r in ROLES if cfg.spec(r).kind not in ("sim", "none")]
        if real:
            raise s.error(real[0] + ".kind", "mixes sim and real drivers; set "
                          "drivers.allow_mixed: true if that is meant")
    return cfg
