"""``sim``: the simulated rig: its own plant, initial tilt, inertia error, sensors and their
models, the disturbances of §5.2, the seed, the integration step and the default duration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

from gpcd.config.plant import read_plant
from gpcd.configreader import Section
from gpcd.model import PlantModel

SENSOR_KINDS = ("ideal", "realistic")
DISTURBANCE_KINDS = ("impulse", "constant", "mass")
MIN_SIM_STEP_S = 1e-5
"""``sim.max_step_s`` at least 10 µs: 1000 RK4 sub-steps per 10 ms period already."""
MAX_SIM_DURATION_S = 86_400.0
"""``sim.duration_s`` at most a day of simulated time."""

T = TypeVar("T")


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
    runs when not given ``--duration``. ``plant``: the simulated plant's own parameters
    (``sim.plant``, either form of ``plant``), None for the design ``plant`` — the gain is always
    designed on ``plant``; ``inertia_error`` applies on top of this one."""

    plant: PlantModel | None = None
    initial_tilt_deg: float = 18.0
    inertia_error: float = 0.0
    sensors: str = "ideal"
    sensor_model: SensorModel = SensorModel()
    disturbances: tuple[Disturbance, ...] = ()
    seed: int = 0
    max_step_s: float = 1e-3
    duration_s: float = 10.0


def _finished(section: Section, value: T) -> T:
    """``value``, once ``section`` has no key left unread (:meth:`Section.finish`)."""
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


def read_sim(s: Section) -> SimConfig:
    """The ``sim`` section."""
    d = SimConfig()
    model = s.section("sensor_model")
    plant = None
    if s.has("plant"):
        section = s.section("plant")
        plant = _finished(section, read_plant(section))
    return SimConfig(
        plant=plant,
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
