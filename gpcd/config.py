"""The configuration: YAML → frozen dataclasses, every key optional with the paper's values.

Sections as in DESIGN.md: ``plant`` (Table 1), ``controller`` (Table 2 with N1 = 1, T = 10 ms),
``estimator``, ``motor``, ``safety``, ``drivers``, ``sim``, ``runtime``. Everything a user can get
wrong is refused here, by file and dotted key, before a port is opened (:class:`ConfigError`).
Driver options are checked by the drivers themselves when they are built (``drivers.registry``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import yaml

from gpcd.configreader import MAX_CONFIG_BYTES, ConfigError, Section, YamlLimit, load_yaml
from gpcd.model import PlantParams

DEFAULT_CONFIG = "sim.yaml"
"""The packaged config used when no ``--config`` is given (``config/sim.yaml`` in the source)."""

ROLES = ("inclinometer", "encoder", "motor")


CONTROLLER_KINDS = ("gpc", "lqr")
MAX_HORIZON = 100_000
"""A horizon beyond this is a typo, not a design: the gain's recursion would take minutes."""
ESTIMATOR_KINDS = ("difference", "filtered", "kalman")
SENSOR_KINDS = ("ideal", "realistic")
DISTURBANCE_KINDS = ("impulse", "constant", "mass")

PLANT_BOUNDS = {"m1": (1e-3, 1e3), "m2": (1e-3, 1e3), "l1": (1e-4, 10.0), "l2": (1e-4, 10.0),
                "i1": (1e-8, 1e3), "i2": (1e-8, 1e3), "g": (0.1, 100.0)}
"""Bounds of Table 1's values [kg, m, kg m², m/s²]: from a gram, a tenth of a millimetre and a
wheel of 10 g at 1 mm to a tonne on a 10 m mast, under a gravity from 0.1 to 100 m/s²
(the Moon: 1.62, Jupiter: 24.8)."""
MAX_POLE_PERIOD = 5.0
"""The open-loop unstable pole √(m̄l g / I) [rad/s] times ``controller.period_s`` at most: the
body's divergence over one period (e^{pT}, 148 here; 1.09 on the paper's rig at T = 10 ms)."""
MIN_TELEMETRY_BYTES = 65_536
"""``runtime.telemetry.max_bytes`` at least this (some 400 rows of ~150 bytes per file)."""
MAX_TELEMETRY_KEEP = 100
"""``runtime.telemetry.keep`` at most this many rotated files (each rotation renames them all)."""
MIN_SIM_STEP_S = 1e-5
"""``sim.max_step_s`` at least 10 µs: 1000 RK4 sub-steps per 10 ms period already."""
MAX_SIM_DURATION_S = 86_400.0
"""``sim.duration_s`` at most a day of simulated time."""


@dataclass(frozen=True)
class ControllerConfig:
    """§3.2: N1 = 1, Np = Nu = ``horizon``; λ; the terminal weight Q (3 or 4 diagonal entries).

    ``kind: gpc`` is the paper's law (eq 13); ``kind: lqr`` the infinite-horizon discrete LQR on
    the same extended model with stage weight CᵀC + diag(terminal_weight) and R = λ (``horizon``
    unused), the baseline of :mod:`gpcd.lqr`.
    """

    kind: str = "gpc"
    period_s: float = 0.01
    horizon: int = 40
    lambda_: float = 40.0
    terminal_weight: tuple[float, ...] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class EstimatorConfig:
    """How the state is estimated from the measured angles (:mod:`gpcd.estimator`).

    ``difference`` (§5.1, backward differences); ``filtered`` (the differences through a
    first-order low-pass of ``cutoff_hz`` [Hz]); ``kalman`` (steady-state Kalman filter on the
    discrete model of eq (3), driven by u; its noise model: an unmodelled torque on the body of
    standard deviation ``process_noise_nm`` [N m] per period, measurement noise
    ``inclinometer_noise_deg`` [deg] and ``encoder_noise_rad`` [rad], standard deviations).
    """

    kind: str = "difference"
    cutoff_hz: float = 20.0
    process_noise_nm: float = 0.1
    inclinometer_noise_deg: float = 0.05
    encoder_noise_rad: float = 1e-3


@dataclass(frozen=True)
class MotorConfig:
    """The command chain: volts = torque / torque_per_volt; torque limit = their product."""

    torque_per_volt: float = 0.25
    voltage_limit: float = 10.0
    sign: int = 1

    @property
    def torque_limit_nm(self) -> float:
        return self.torque_per_volt * self.voltage_limit


@dataclass(frozen=True)
class SafetyConfig:
    """Arming and the latched faults of DESIGN.md's safety section (degrees, rad/s, seconds)."""

    arming: str = "auto"
    engage_tilt_deg: float = 20.0
    max_tilt_deg: float = 35.0
    max_wheel_speed_rad_s: float = 1500.0
    sensor_timeout_s: float = 0.05
    max_overruns: int = 10


@dataclass(frozen=True)
class DriverSpec:
    """One role's driver: its ``kind`` and the remaining keys, checked by the driver itself."""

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

    @property
    def all_sim(self) -> bool:
        return all(self.spec(r).kind in ("sim", "none") for r in ROLES)


@dataclass(frozen=True)
class InclinometerModel:
    """The simulated inclinometer of ``sim.sensors: realistic`` (:mod:`sim.sensors`).

    Samples at ``rate_hz`` [Hz] of the true angle plus ``bias_deg`` through a first-order low-pass
    of ``bandwidth_hz`` [Hz], plus white noise of standard deviation ``noise_deg``, rounded to
    ``resolution_deg`` (0: none), delivered ``latency_s`` [s] after it was taken.
    """

    rate_hz: float = 100.0
    noise_deg: float = 0.05
    resolution_deg: float = 0.01
    bandwidth_hz: float = 30.0
    latency_s: float = 0.005
    bias_deg: float = 0.0


@dataclass(frozen=True)
class EncoderModel:
    """The simulated wheel encoder: ``counts_per_rev`` quantisation, sampled at ``rate_hz``."""

    counts_per_rev: int = 2000
    rate_hz: float = 1000.0


@dataclass(frozen=True)
class DriveModel:
    """The simulated drive: a current limit, and optionally a voltage-mode motor with back-EMF.

    The torque is at most ``current_limit_a`` × ``torque_constant_nm_per_a``. With ``back_emf``
    the drive applies V = clamp(R u / k_t, ±``supply_v``) and the wheel gets
    k_t (V − k_t θ̇2) / R, so the torque shrinks as the wheel speeds up. Defaults: maxon
    EC-powermax 30 (200 W, 48 V): 0.0276 N m/A, 0.386 Ω; 30 A, the peak current of a drive
    for it (maxon ESCON 70/10, EPOS4 70/15), gives 0.828 N m.
    """

    current_limit_a: float = 30.0
    torque_constant_nm_per_a: float = 0.0276
    back_emf: bool = False
    supply_v: float = 48.0
    resistance_ohm: float = 0.386

    @property
    def torque_limit_nm(self) -> float:
        return self.current_limit_a * self.torque_constant_nm_per_a


@dataclass(frozen=True)
class SensorModel:
    inclinometer: InclinometerModel = InclinometerModel()
    encoder: EncoderModel = EncoderModel()
    drive: DriveModel = DriveModel()


@dataclass(frozen=True)
class Disturbance:
    """One entry of ``sim.disturbances`` (paper §5.2), times in plant seconds from the start.

    ``impulse``: ``torque_nm`` on the body during [``start_s``, ``start_s`` + ``duration_s``) — a
    push. ``constant``: ``torque_nm`` from ``start_s`` on. ``mass``: ``mass_kg`` fixed on the body
    from ``start_s`` on, at ``distance_m`` from the pivot and ``angle_deg`` from the body's axis
    (towards +θ1): it adds m d cos(angle) to m̄l, m d² to I, and m g d sin(angle) cos θ1 of torque.
    """

    kind: str
    start_s: float = 0.0
    duration_s: float = 0.0
    torque_nm: float = 0.0
    mass_kg: float = 0.0
    distance_m: float = 0.0
    angle_deg: float = 0.0


@dataclass(frozen=True)
class SimConfig:
    """§4: the initial tilt [deg] and the inertia error ΔI of eq (14) as a fraction; §5.2's
    disturbances; the sensors (``ideal``: exact angles, stamped when polled; ``realistic``: the
    ``sensor_model``), their noise seeded by ``seed``; ``duration_s`` [s], what ``gpcd simulate``
    runs when not given ``--duration``."""

    initial_tilt_deg: float = 18.0
    inertia_error: float = 0.0
    sensors: str = "ideal"
    sensor_model: SensorModel = SensorModel()
    disturbances: tuple[Disturbance, ...] = ()
    seed: int = 0
    max_step_s: float = 1e-3
    duration_s: float = 10.0


@dataclass(frozen=True)
class RealtimeConfig:
    enabled: bool = True
    priority: int = 80
    cpu: int | None = None
    lock_memory: bool = True


@dataclass(frozen=True)
class TelemetryConfig:
    path: str | None = None
    max_bytes: int = 100_000_000
    keep: int = 5


@dataclass(frozen=True)
class RuntimeConfig:
    realtime: RealtimeConfig = RealtimeConfig()
    runtime_dir: str | None = None
    state_dir: str | None = None
    telemetry: TelemetryConfig = TelemetryConfig()


@dataclass(frozen=True)
class Config:
    source: str = "<defaults>"
    plant: PlantParams = PlantParams()
    controller: ControllerConfig = ControllerConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    motor: MotorConfig = MotorConfig()
    safety: SafetyConfig = SafetyConfig()
    drivers: DriversConfig = DriversConfig()
    sim: SimConfig = SimConfig()
    runtime: RuntimeConfig = RuntimeConfig()


def _plant(s: Section) -> PlantParams:
    d = PlantParams()
    return PlantParams(**{name: s.number(name, getattr(d, name), minval=low, maxval=high)
                          for name, (low, high) in PLANT_BOUNDS.items()})


def _controller(s: Section) -> ControllerConfig:
    d = ControllerConfig()
    return ControllerConfig(
        kind=s.choice("kind", d.kind, CONTROLLER_KINDS),
        period_s=s.number("period_s", d.period_s, minval=1e-5, maxval=1.0),
        horizon=s.integer("horizon", d.horizon, minval=1, maxval=MAX_HORIZON),
        lambda_=s.number("lambda", d.lambda_, minval=1e-6, maxval=1e9),
        terminal_weight=s.numbers("terminal_weight", d.terminal_weight, lengths=(3, 4), minval=0.0,
                                  maxval=1e9),
    )


def _check_pole_period(s: Section, plant: PlantParams, period_s: float) -> None:
    """Refuse a period the body diverges over by more than e^:data:`MAX_POLE_PERIOD`: the
    discretised model and the gain's recursion would overflow (and no loop could hold it)."""
    pole = plant.unstable_pole
    if pole * period_s > MAX_POLE_PERIOD:
        raise s.error("period_s", f"{period_s:g} s is too long for the plant: its unstable pole "
                      f"is {pole:.4g} rad/s, pole x period must be <= {MAX_POLE_PERIOD:g}")


def _estimator(s: Section) -> EstimatorConfig:
    d = EstimatorConfig()
    return EstimatorConfig(
        kind=s.choice("kind", d.kind, ESTIMATOR_KINDS),
        cutoff_hz=s.number("cutoff_hz", d.cutoff_hz, above=0.0, maxval=1e5),
        process_noise_nm=s.number("process_noise_nm", d.process_noise_nm, minval=1e-4,
                                  maxval=100.0),
        inclinometer_noise_deg=s.number("inclinometer_noise_deg", d.inclinometer_noise_deg,
                                        minval=1e-4, maxval=10.0),
        encoder_noise_rad=s.number("encoder_noise_rad", d.encoder_noise_rad, minval=1e-7,
                                   maxval=1.0),
    )


def _motor(s: Section) -> MotorConfig:
    d = MotorConfig()
    return MotorConfig(
        torque_per_volt=s.number("torque_per_volt", d.torque_per_volt, above=0.0, maxval=1e3),
        voltage_limit=s.number("voltage_limit", d.voltage_limit, above=0.0, maxval=1e3),
        sign=s.sign("sign", d.sign),
    )


def _safety(s: Section, default_arming: str) -> SafetyConfig:
    d = SafetyConfig()
    max_tilt = s.number("max_tilt_deg", d.max_tilt_deg, above=0.0, maxval=90.0)
    engage = s.number("engage_tilt_deg", d.engage_tilt_deg, above=0.0)
    if engage >= max_tilt:
        raise s.error("engage_tilt_deg", f"must be below safety.max_tilt_deg ({max_tilt:g})")
    return SafetyConfig(
        arming=s.choice("arming", default_arming, ("auto", "manual")),
        engage_tilt_deg=engage,
        max_tilt_deg=max_tilt,
        max_wheel_speed_rad_s=s.number("max_wheel_speed_rad_s", d.max_wheel_speed_rad_s, above=0.0,
                                       maxval=1e5),
        sensor_timeout_s=s.number("sensor_timeout_s", d.sensor_timeout_s, above=0.0, maxval=10.0),
        max_overruns=s.integer("max_overruns", d.max_overruns, minval=1, maxval=1_000_000),
    )


def _driver(s: Section, role: str) -> DriverSpec:
    from drivers.registry import BUILTIN, known_kinds

    # A built-in kind is taken without listing the installed plug-ins (an entry-point scan of
    # every distribution: tens of ms on each control command's start).
    kind = s.string("kind", "sim")
    if kind not in BUILTIN[role]:
        kind = s.choice("kind", "sim", known_kinds(role))
    options = {k: v for k, v in s.data.items() if k != "kind"}
    return DriverSpec(kind, MappingProxyType(options), s.prefix)


def _drivers(s: Section) -> DriversConfig:
    specs = {role: _driver(s.section(role), role) for role in ROLES}
    cfg = DriversConfig(**specs, allow_mixed=s.boolean("allow_mixed", False))
    sims = [r for r in ROLES if cfg.spec(r).kind == "sim"]
    if sims and len(sims) < len(ROLES) and not cfg.allow_mixed:
        real = [r for r in ROLES if cfg.spec(r).kind not in ("sim", "none")]
        if real:
            raise s.error(real[0] + ".kind", "mixes sim and real drivers; set "
                          "drivers.allow_mixed: true if that is meant")
    return cfg


def _finished(section: Section, value: Any) -> Any:
    section.finish()
    return value


def _sensor_model(s: Section) -> SensorModel:
    i, e, r = s.section("inclinometer"), s.section("encoder"), s.section("drive")
    di, de, dr = InclinometerModel(), EncoderModel(), DriveModel()
    incl = InclinometerModel(
        rate_hz=i.number("rate_hz", di.rate_hz, minval=1.0, maxval=1e5),
        noise_deg=i.number("noise_deg", di.noise_deg, minval=0.0, maxval=10.0),
        resolution_deg=i.number("resolution_deg", di.resolution_deg, minval=0.0, maxval=10.0),
        bandwidth_hz=i.number("bandwidth_hz", di.bandwidth_hz, minval=0.01, maxval=1e5),
        latency_s=i.number("latency_s", di.latency_s, minval=0.0, maxval=1.0),
        bias_deg=i.number("bias_deg", di.bias_deg, minval=-45.0, maxval=45.0),
    )
    enc = EncoderModel(
        counts_per_rev=e.integer("counts_per_rev", de.counts_per_rev, minval=1, maxval=1 << 31),
        rate_hz=e.number("rate_hz", de.rate_hz, minval=1.0, maxval=1e5),
    )
    drive = DriveModel(
        current_limit_a=r.number("current_limit_a", dr.current_limit_a, above=0.0, maxval=1e4),
        torque_constant_nm_per_a=r.number("torque_constant_nm_per_a",
                                          dr.torque_constant_nm_per_a, above=0.0, maxval=100.0),
        back_emf=r.boolean("back_emf", dr.back_emf),
        supply_v=r.number("supply_v", dr.supply_v, above=0.0, maxval=1e4),
        resistance_ohm=r.number("resistance_ohm", dr.resistance_ohm, minval=1e-6, maxval=1e4),
    )
    return SensorModel(_finished(i, incl), _finished(e, enc), _finished(r, drive))


def _disturbance(s: Section) -> Disturbance:
    kind = s.choice("kind", "", DISTURBANCE_KINDS) if s.has("kind") else None
    if kind is None:
        raise s.error("kind", f"is required: one of {', '.join(DISTURBANCE_KINDS)}")
    start = s.number("start_s", 0.0, minval=0.0, maxval=MAX_SIM_DURATION_S)
    if kind == "impulse":
        return Disturbance(kind, start, duration_s=s.number("duration_s", 0.1, above=0.0,
                                                            maxval=MAX_SIM_DURATION_S),
                           torque_nm=s.number("torque_nm", 0.0, minval=-1e4, maxval=1e4))
    if kind == "constant":
        return Disturbance(kind, start, torque_nm=s.number("torque_nm", 0.0, minval=-1e4,
                                                           maxval=1e4))
    return Disturbance(kind, start, mass_kg=s.number("mass_kg", 0.0, above=0.0, maxval=1e4),
                       distance_m=s.number("distance_m", 0.0, minval=0.0, maxval=100.0),
                       angle_deg=s.number("angle_deg", 0.0, minval=-180.0, maxval=180.0))


def _disturbances(s: Section) -> tuple[Disturbance, ...]:
    items = s.raw("disturbances", [])
    if items is None:
        return ()
    if not isinstance(items, list):
        raise s.error("disturbances", "must be a list of mappings")
    found = []
    for n, item in enumerate(items):
        entry = Section(s.source, f"{s.key('disturbances')}[{n}]", item)
        found.append(_finished(entry, _disturbance(entry)))
    return tuple(found)


def _sim(s: Section) -> SimConfig:
    d = SimConfig()
    model = s.section("sensor_model")
    return SimConfig(
        initial_tilt_deg=s.number("initial_tilt_deg", d.initial_tilt_deg,
                                  minval=-90.0, maxval=90.0),
        inertia_error=s.number("inertia_error", d.inertia_error, minval=-0.99, maxval=100.0),
        sensors=s.choice("sensors", d.sensors, SENSOR_KINDS),
        sensor_model=_finished(model, _sensor_model(model)),
        disturbances=_disturbances(s),
        seed=s.integer("seed", d.seed, minval=0, maxval=(1 << 64) - 1),
        max_step_s=s.number("max_step_s", d.max_step_s, minval=MIN_SIM_STEP_S, maxval=0.1),
        duration_s=s.number("duration_s", d.duration_s, above=0.0, maxval=MAX_SIM_DURATION_S),
    )


def _telemetry_path(t: Section, base: Path | None) -> str | None:
    """``runtime.telemetry.path``; a relative one is taken from ``base``, the config file's
    folder (None for a config that is no file, such as the packaged default: the working
    directory the daemon starts in)."""
    path = t.optional_string("path")
    if path is None:
        return None
    if not path.strip():
        raise t.error("path", "must name a file, not an empty string")
    if base is None or Path(path).is_absolute():
        return path
    return str(base / path)


def _runtime(s: Section, base: Path | None) -> RuntimeConfig:
    r = s.section("realtime")
    realtime = RealtimeConfig(
        enabled=r.boolean("enabled", True),
        priority=r.integer("priority", 80, minval=1, maxval=99),
        cpu=r.optional_integer("cpu", minval=0, maxval=1023),
        lock_memory=r.boolean("lock_memory", True),
    )
    r.finish()
    t = s.section("telemetry")
    telemetry = TelemetryConfig(
        path=_telemetry_path(t, base),
        max_bytes=t.integer("max_bytes", TelemetryConfig.max_bytes, minval=MIN_TELEMETRY_BYTES,
                            maxval=1 << 50),
        keep=t.integer("keep", TelemetryConfig.keep, minval=0, maxval=MAX_TELEMETRY_KEEP),
    )
    t.finish()
    return RuntimeConfig(realtime=realtime, runtime_dir=s.optional_string("runtime_dir"),
                         state_dir=s.optional_string("state_dir"), telemetry=telemetry)


_SECTIONS = ("plant", "controller", "estimator", "motor", "safety", "drivers", "sim", "runtime")


def from_mapping(data: Any, source: str, base: Path | None = None) -> Config:
    """Build and check a :class:`Config` from a parsed YAML document; relative paths in it are
    taken from ``base`` (the config file's folder), or left relative when None."""
    top = Section(source, "", data)
    readers = {name: top.section(name) for name in _SECTIONS if top.has(name)}
    top.finish()

    def read(name: str, reader: Any, *extra: Any) -> Any:
        section = readers.get(name) or Section(source, name, None)
        value = reader(section, *extra)
        section.finish()
        return value

    drivers = read("drivers", _drivers)
    plant = read("plant", _plant)
    controller = read("controller", _controller)
    _check_pole_period(readers.get("controller") or Section(source, "controller", None), plant,
                       controller.period_s)
    return Config(
        source=source,
        plant=plant,
        controller=controller,
        estimator=read("estimator", _estimator),
        motor=read("motor", _motor),
        safety=read("safety", _safety, "auto" if drivers.all_sim else "manual"),
        drivers=drivers,
        sim=read("sim", _sim),
        runtime=read("runtime", _runtime, base),
    )


def parse(text: str, source: str, base: Path | None = None) -> Config:
    """Parse YAML text; a syntax error is named by its line. ``base``: as for
    :func:`from_mapping`."""
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or "invalid YAML"
        where = f"line {mark.line + 1}" if mark is not None else ""
        if isinstance(exc, YamlLimit):
            raise ConfigError(source, where, f"refused: {problem}") from None
        raise ConfigError(source, where, f"YAML syntax error: {problem}") from None
    return from_mapping(data, source, base)


def load(path: str | Path | None = None) -> Config:
    """Load ``path``, or the packaged sim default when ``path`` is None. A relative
    ``runtime.telemetry.path`` is taken from the file's folder."""
    if path is None:
        text = resources.files("gpcd.configs").joinpath(DEFAULT_CONFIG).read_text("utf-8")
        return parse(text, f"<packaged {DEFAULT_CONFIG}>")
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
    return parse(text, str(p), Path(os.path.abspath(p)).parent)

