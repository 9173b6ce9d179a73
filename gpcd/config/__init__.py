"""The configuration: YAML → frozen dataclasses, every key optional with the paper's values.

Sections as in DESIGN.md, each read beside its dataclass and bounds in a module of this
package: ``plant`` (Table 1), ``controller`` (Table 2 with N1 = 1, T = 10 ms), ``estimator``,
``motor``, ``safety``, ``drivers``, ``sim``, ``runtime``. Everything a user can get wrong is
refused here, by file and dotted key, before a port is opened (:class:`ConfigError`). The config
imports no driver: driver options are checked by the registry when it builds them
(``drivers.registry``), driver kinds here against the registry's ``driver_kinds`` when the caller
passes it (:mod:`gpcd.config.drivers`). This module is the package's public face: :func:`load`,
:func:`parse`, :func:`from_mapping`, :class:`Config` and every section's dataclass.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from gpcd.config.controller import (
    ControllerConfig,
    ExcitationConfig,
    check_excitation,
    check_pole_period,
    read_controller,
)
from gpcd.config.drivers import ROLES, DriverKinds, DriversConfig, DriverSpec, read_drivers
from gpcd.config.estimator import EstimatorConfig, read_estimator
from gpcd.config.motor import MotorConfig, read_motor
from gpcd.config.plant import read_plant
from gpcd.config.runtime import RealtimeConfig, RuntimeConfig, TelemetryConfig, read_runtime
from gpcd.config.safety import SafetyConfig, read_safety
from gpcd.config.sim import (
    Disturbance,
    DriveModel,
    EncoderModel,
    InclinometerModel,
    SensorModel,
    SimConfig,
    read_sim,
)
from gpcd.configreader import MAX_CONFIG_BYTES, ConfigError, Section, YamlLimit, load_yaml
from gpcd.model import PlantModel, PlantParams

__all__ = [
    "DEFAULT_CONFIG", "ROLES", "Config", "ControllerConfig", "Disturbance", "DriveModel",
    "DriverKinds", "DriverSpec", "DriversConfig", "EncoderModel", "EstimatorConfig",
    "ExcitationConfig", "InclinometerModel", "MotorConfig", "RealtimeConfig", "RuntimeConfig",
    "SafetyConfig",
    "SensorModel", "SimConfig", "TelemetryConfig", "from_mapping", "load", "parse",
]

DEFAULT_CONFIG = "sim.yaml"
"""The packaged config used when no ``--config`` is given (``config/sim.yaml`` in the source)."""


@dataclass(frozen=True)
class Config:
    source: str = "<defaults>"
    plant: PlantModel = PlantParams()
    controller: ControllerConfig = ControllerConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    motor: MotorConfig = MotorConfig()
    safety: SafetyConfig = SafetyConfig()
    drivers: DriversConfig = DriversConfig()
    sim: SimConfig = SimConfig()
    runtime: RuntimeConfig = RuntimeConfig()

    @property
    def sim_plant(self) -> PlantModel:
        """The plant the simulator runs: ``sim.plant``, else the design ``plant``."""
        return self.plant if self.sim.plant is None else self.sim.plant


_SECTIONS = ("plant", "controller", "estimator", "motor", "safety", "drivers", "sim", "runtime")


def from_mapping(data: Any, source: str, base: Path | None = None,
                 driver_kinds: DriverKinds | None = None) -> Config:
    """Build and check a :class:`Config` from a parsed YAML document; relative paths in it are
    taken from ``base`` (the config file's folder), or left relative when None; each driver kind
    one of ``driver_kinds`` when given (else it is the registry's to refuse when it builds)."""
    top = Section(source, "", data)
    readers = {name: top.section(name) for name in _SECTIONS if top.has(name)}
    top.finish()

    def read(name: str, reader: Any, *extra: Any) -> Any:
        section = readers.get(name) or Section(source, name, None)
        value = reader(section, *extra)
        section.finish()
        return value

    drivers = read("drivers", read_drivers, driver_kinds)
    plant = read("plant", read_plant)
    controller = read("controller", read_controller)
    controller_section = readers.get("controller") or Section(source, "controller", None)
    check_pole_period(controller_section, plant, controller.period_s)
    motor = read("motor", read_motor)
    check_excitation(controller_section, controller, motor.torque_limit_nm)
    return Config(
        source=source,
        plant=plant,
        controller=controller,
        estimator=read("estimator", read_estimator),
        motor=motor,
        safety=read("safety", read_safety, "auto" if drivers.all_sim else "manual"),
        drivers=drivers,
        sim=read("sim", read_sim),
        runtime=read("runtime", read_runtime, base),
    )


def parse(text: str, source: str, base: Path | None = None,
          driver_kinds: DriverKinds | None = None) -> Config:
    """Parse YAML text; a syntax error is named by its line. ``base`` and ``driver_kinds``: as
    for :func:`from_mapping`."""
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or "invalid YAML"
        where = f"line {mark.line + 1}" if mark is not None else ""
        if isinstance(exc, YamlLimit):
            raise ConfigError(source, where, f"refused: {problem}") from None
        raise ConfigError(source, where, f"YAML syntax error: {problem}") from None
    return from_mapping(data, source, base, driver_kinds)


def load(path: str | Path | None = None, driver_kinds: DriverKinds | None = None) -> Config:
    """Load ``path``, or the packaged sim default when ``path`` is None. A relative
    ``runtime.telemetry.path`` is taken from the file's folder; ``driver_kinds``: as for
    :func:`from_mapping`."""
    if path is None:
        text = resources.files("gpcd.configs").joinpath(DEFAULT_CONFIG).read_text("utf-8")
        return parse(text, f"<packaged {DEFAULT_CONFIG}>", driver_kinds=driver_kinds)
    p = Path(path)
    try:
        with p.open("rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)  # never more: a huge file is refused unread
        if len(data) > MAX_CONFIG_BYTES:
            raise ConfigError(str(p), "", f"refused: larger than {MAX_CONFIG_BYTES} bytes")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), "", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "", "cannot read: a directory") from None
    except PermissionError:
        raise ConfigError(str(p), "", "cannot read: permission denied") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), "", f"cannot read: not UTF-8 (byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror or 'I/O error'}") from None
    return parse(text, str(p), Path(os.path.abspath(p)).parent, driver_kinds)

