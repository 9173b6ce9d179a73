"""``safety``: arming and the limits that latch a fault (DESIGN.md's safety section)."""

from __future__ import annotations

from dataclasses import dataclass

from gpcd.configreader import Section


@dataclass(frozen=True)
class SafetyConfig:
    """Arming and the latched faults of DESIGN.md's safety section (degrees, rad/s, seconds)."""

    arming: str = "auto"
    engage_tilt_deg: float = 20.0
    max_tilt_deg: float = 35.0
    max_wheel_speed_rad_s: float = 1500.0
    sensor_timeout_s: float = 0.05
    max_overruns: int = 10


def read_safety(s: Section, default_arming: str) -> SafetyConfig:
    """The ``safety`` section; ``arming`` defaults to ``default_arming`` (``auto`` for sim
    drivers only, :attr:`gpcd.config.drivers.DriversConfig.all_sim`)."""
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
