"""``estimator``: how the state is estimated from the measured angles."""

from __future__ import annotations

from dataclasses import dataclass

from gpcd.configreader import Section

ESTIMATOR_KINDS = ("difference", "filtered", "kalman")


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


def read_estimator(s: Section) -> EstimatorConfig:
    """The ``estimator`` section."""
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
