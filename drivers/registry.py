"""``kind`` → driver class, imported lazily; third-party kinds through the entry-point group
``gpcd.drivers`` with names ``<role>.<kind>`` (``encoder.myencoder = "pkg.mod:Class"``)."""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from importlib import metadata
from typing import cast

from drivers.base import (
    ROLES,
    Driver,
    DriverContext,
    DriverSpec,
    Inclinometer,
    MotorOutput,
    WheelEncoder,
)
from gpcd.configreader import ConfigError, Section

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


def _plugins(role: str) -> dict[str, metadata.EntryPoint]:
    """The installed entry points of ``role``, by kind."""
    found = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        prefix, _, kind = ep.name.partition(".")
        if prefix == role and kind:
            found[kind] = ep
    return found


def known_kinds(role: str) -> list[str]:
    """Every kind usable for ``role``: built in, then installed plug-ins."""
    return [*BUILTIN[role], *(k for k in _plugins(role) if k not in BUILTIN[role])]


def driver_class(role: str, kind: str, source: str = "<defaults>") -> type[Driver]:
    """Import the class behind ``kind`` for ``role``.

    An unknown kind, a plug-in that fails to import or one that is not a subclass of the role's
    base is a :class:`ConfigError` on ``drivers.<role>.kind`` of ``source``: one line, exit
    status 2, naming the entry point and the reason (as python-can wraps a failing interface).
    A built-in kind is found without listing the plug-ins (an entry-point scan of every
    installed distribution: tens of ms).
    """
    key = f"drivers.{role}.kind"
    builtin = BUILTIN[role].get(kind)
    if builtin is not None:
        module, _, name = builtin.partition(":")
        return cast(type[Driver], getattr(importlib.import_module(module), name))
    ep = _plugins(role).get(kind)
    if ep is None:
        raise ConfigError(source, key, f"must be one of {', '.join(known_kinds(role))}, "
                          f"not {kind!r}")
    where = f"plug-in {ep.name} = {ep.value!r} (entry point group {ENTRY_POINT_GROUP})"
    try:
        cls = ep.load()
    except Exception as exc:  # noqa: BLE001 - any failure of third-party code is one line
        raise ConfigError(source, key, f"{where} cannot be loaded: {type(exc).__name__}: "
                          f"{exc}") from None
    base = _BASES[role]
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ConfigError(source, key, f"{where} is not a subclass of "
                          f"{base.__module__}.{base.__name__}")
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
        """The three :func:`opened`, in the order of the roles."""
        with opened(self.inclinometer, self.encoder, motor=self.motor):
            yield self


@contextmanager
def opened(*sensors: Driver, motor: MotorOutput) -> Iterator[MotorOutput]:
    """Open ``sensors`` in order and then ``motor``, write zero to it, and on the way out
    (normal or not) zero the motor again, then close them in reverse order, each step attempted
    even when an earlier one failed. A driver whose ``open`` raised is not closed; the drivers
    opened before it are. The motor's zero on the way out is its last command: a caller that
    must know whether it went out reads ``motor.zero_failed`` afterwards. ``gpcd zero`` opens a
    motor alone."""
    with ExitStack() as stack:
        for d in (*sensors, motor):
            d.open()
            stack.callback(d.close)
        stack.callback(motor.zero)
        motor.zero()
        yield motor


def build(spec: DriverSpec, role: str, ctx: DriverContext) -> Driver:
    """Build one driver from its spec; its kind is checked here and its options by the driver
    (ConfigError)."""
    options = Section(ctx.source, spec.key, dict(spec.options))
    driver = driver_class(role, spec.kind, ctx.source).from_options(options, ctx)
    options.finish()
    return driver


def build_all(ctx: DriverContext) -> Drivers:
    """The three drivers of ``ctx.specs``."""
    return Drivers(*(build(ctx.specs[role], role, ctx) for role in ROLES))  # type: ignore[arg-type]
