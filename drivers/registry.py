"""``kind`` → driver class, imported lazily; third-party kinds through the entry-point group
``gpcd.drivers`` with names ``<role>.<kind>`` (``encoder.myencoder = "pkg.mod:Class"``)."""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, cast

from drivers.base import Driver, DriverContext, Inclinometer, MotorOutput, WheelEncoder

if TYPE_CHECKING:
    from gpcd.config import DriverSpec

ENTRY_POINT_GROUP = "gpcd.drivers"

BUILTIN: dict[str, dict[str, str]] = {
    "inclinometer": {
        "sim": "sim.drivers:SimInclinometer",
        "serial": "drivers.serial_inclinometer:SerialInclinometer",
    },
    "encoder": {
        "sim": "sim.drivers:SimEncoder",
        "counter": "drivers.counter:CounterEncoder",
        "can": "drivers.can_encoder:CanEncoder",
    },
    "motor": {
        "sim": "sim.drivers:SimMotor",
        "none": "drivers.none:NullMotor",
        "iio-dac": "drivers.iio_dac:IioDac",
        "can": "drivers.can_motor:CanMotor",
    },
}

_BASES: dict[str, type] = {
    "inclinometer": Inclinometer, "encoder": WheelEncoder, "motor": MotorOutput,
}


def _plugins(role: str) -> dict[str, str]:
    found = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        prefix, _, kind = ep.name.partition(".")
        if prefix == role and kind:
            found[kind] = ep.value
    return found


def known_kinds(role: str) -> list[str]:
    """Every kind usable for ``role``: built in, then installed plug-ins."""
    return [*BUILTIN[role], *(k for k in _plugins(role) if k not in BUILTIN[role])]


def driver_class(role: str, kind: str) -> type[Driver]:
    """Import the class behind ``kind`` for ``role``."""
    target = BUILTIN[role].get(kind) or _plugins(role).get(kind)
    if target is None:
        raise KeyError(f"no {role} driver of kind {kind!r}")
    module, _, name = target.partition(":")
    cls = getattr(importlib.import_module(module), name)
    if not (isinstance(cls, type) and issubclass(cls, _BASES[role])):
        raise TypeError(f"{target} is not a {_BASES[role].__name__}")
    return cast(type[Driver], cls)


@dataclass
class Drivers:
    inclinometer: Inclinometer
    encoder: WheelEncoder
    motor: MotorOutput

    def all(self) -> tuple[Driver, Driver, Driver]:
        return (self.inclinometer, self.encoder, self.motor)

    @contextmanager
    def opened(self) -> Iterator[Drivers]:
        """Open the three in order, write zero to the motor, and on the way out (normal or not)
        zero the motor again, then close them in reverse order, each step attempted even when an
        earlier one failed. A driver whose ``open`` raised is not closed; the drivers opened
        before it are. The motor's zero on the way out is its last command: a caller that must
        know whether it went out reads ``motor.zero_failed`` afterwards."""
        with ExitStack() as stack:
            for d in self.all():
                d.open()
                stack.callback(d.close)
                if d is self.motor:
                    stack.callback(d.zero)
                    d.zero()
            yield self


def build(spec: DriverSpec, role: str, ctx: DriverContext) -> Driver:
    """Build one driver from its spec; its options are checked by the driver (ConfigError)."""
    from gpcd.configreader import Section

    options = Section(ctx.config.source, spec.key, dict(spec.options))
    driver = driver_class(role, spec.kind).from_options(options, ctx)
    options.finish()
    return driver


def build_all(ctx: DriverContext) -> Drivers:
    """The three drivers of ``ctx.config``."""
    cfg = ctx.config.drivers
    return Drivers(
        inclinometer=build(cfg.inclinometer, "inclinometer", ctx),  # type: ignore[arg-type]
        encoder=build(cfg.encoder, "encoder", ctx),  # type: ignore[arg-type]
        motor=build(cfg.motor, "motor", ctx),  # type: ignore[arg-type]
    )
