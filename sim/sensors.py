"""Realistic sensing and actuation for ``sim.sensors: realistic`` (``sim.sensor_model``).

Each model is driven by plant time — the rig calls :meth:`tick` at the sensor's own instants as it
integrates up to the clock — never by how often the loop polls, so the daemon's real clock with its
irregular polls sees the same sensor as ``gpcd simulate``'s lockstep. Noise is drawn from a seeded
numpy Generator in blocks ahead of time; per sample only floats are touched.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the rig builds the Generator: an ideal-sensor sim never loads numpy
    import numpy as np

from drivers.base import Sample
from gpcd.config import DriveModel, EncoderModel, InclinometerModel

NEVER_NS = 1 << 62
"""An event time that never comes."""

FILTER_TICK_HZ = 1000.0
"""The inclinometer's internal filter runs at least this fast, however slowly it samples."""


class NoiseBlock:
    """Standard normal draws from ``rng``, ``size`` at a time (one numpy call per block)."""

    __slots__ = ("rng", "size", "values", "index")

    def __init__(self, rng: np.random.Generator, size: int = 4096) -> None:
        self.rng = rng
        self.size = size
        self.values: list[float] = []
        self.index = 0

    def next(self) -> float:
        i = self.index
        if i >= len(self.values):
            self.values = self.rng.standard_normal(self.size).tolist()
            i = 0
        self.index = i + 1
        return self.values[i]


class _Awaiting:
    """The newest sample that has arrived, waiting in ``value``/``stamp_ns`` until polled."""

    __slots__ = ("value", "stamp_ns", "fresh")
    value: float
    stamp_ns: int
    fresh: bool

    def _take(self, sample: Sample) -> bool:
        """Hand the waiting sample to ``sample``; False if none arrived since the last take."""
        if not self.fresh:
            return False
        sample.value = self.value
        sample.stamp_ns = self.stamp_ns
        self.fresh = False
        return True


class InclinometerSim(_Awaiting):
    """θ1 + bias through a first-order low-pass (``bandwidth_hz``), plus white noise, rounded to
    the resolution, taken at ``rate_hz`` and delivered ``latency_s`` later.

    The low-pass is updated on an internal tick of at least :data:`FILTER_TICK_HZ`: exponential
    decay over the tick, driven by the input's trapezoidal mean over it; samples are taken on
    every ``decimation``-th tick. Samples in flight sit in a small preallocated ring; the newest
    one that has arrived waits in ``value``/``stamp_ns`` until polled, older arrivals are dropped.

    The sensor streams before the run, as a rig's does before its loop starts: the body held at
    ``theta1`` [rad] since before ``start_ns``, so the first poll finds the sample taken one
    latency (or more) earlier, and the samples taken within the last latency are in flight.
    """

    __slots__ = ("tick_ns", "decimation", "phase", "next_ns", "latency_ns", "decay", "bias",
                 "noise", "resolution", "noise_block", "state", "last_input",
                 "ring_value", "ring_arrival", "head", "tail")

    def __init__(self, model: InclinometerModel, rng: np.random.Generator, start_ns: int,
                 theta1: float = 0.0) -> None:
        period_ns = 1e9 / model.rate_hz
        self.decimation = max(1, math.ceil(FILTER_TICK_HZ / model.rate_hz))
        self.tick_ns = max(1, round(period_ns / self.decimation))
        self.phase = 0
        self.next_ns = start_ns
        self.latency_ns = round(model.latency_s * 1e9)
        self.decay = math.exp(-2.0 * math.pi * model.bandwidth_hz * self.tick_ns * 1e-9)
        self.bias = math.radians(model.bias_deg)
        self.noise = math.radians(model.noise_deg)
        self.resolution = math.radians(model.resolution_deg)
        self.noise_block = NoiseBlock(rng)
        # In flight at once: at most the samples taken within one latency, plus the one being added.
        size = self.latency_ns // (self.tick_ns * self.decimation) + 3
        self.ring_value = [0.0] * size
        self.ring_arrival = [0] * size
        self.head = self.tail = 0
        self.value = 0.0
        self.stamp_ns = start_ns
        self.fresh = False
        self._stream_before(start_ns, theta1)

    def _stream_before(self, start_ns: int, theta1: float) -> None:
        """The samples of the stream before ``start_ns``, the body held at ``theta1`` [rad]: the
        newest arrived one waiting, the later ones in flight (the filter settled on it)."""
        x = theta1 + self.bias
        self.state = self.last_input = x
        every_ns = self.tick_ns * self.decimation
        taken = start_ns - every_ns * (self.latency_ns // every_ns + 1)
        while taken < start_ns:
            self._sample(x, taken)
            taken += every_ns
        self._deliver(start_ns)

    def tick(self, t_ns: int, theta1: float) -> None:
        """Filter up to ``t_ns`` with the true angle now ``theta1`` [rad]; sample when due."""
        x = theta1 + self.bias
        d = self.decay
        self.state = d * self.state + (1.0 - d) * 0.5 * (x + self.last_input)
        self.last_input = x
        if self.phase == 0:
            self._deliver(t_ns)
            self._sample(self.state, t_ns)
        self.phase = (self.phase + 1) % self.decimation
        self.next_ns = t_ns + self.tick_ns

    def _sample(self, filtered: float, taken_ns: int) -> None:
        """Take a sample of the filter's output ``filtered`` [rad] at ``taken_ns``: noise, then
        the resolution's quantisation; in flight until one latency later."""
        value = filtered + self.noise * self.noise_block.next()
        if self.resolution > 0.0:
            value = self.resolution * round(value / self.resolution)
        self.ring_value[self.tail] = value
        self.ring_arrival[self.tail] = taken_ns + self.latency_ns
        self.tail = (self.tail + 1) % len(self.ring_value)

    def _deliver(self, now_ns: int) -> None:
        """Move every sample arrived by ``now_ns`` out of the ring; the newest one is kept."""
        n = len(self.ring_value)
        while self.head != self.tail and self.ring_arrival[self.head] <= now_ns:
            self.value = self.ring_value[self.head]
            self.stamp_ns = self.ring_arrival[self.head]
            self.fresh = True
            self.head = (self.head + 1) % n

    def poll(self, now_ns: int, sample: Sample) -> bool:
        """Put the newest sample arrived by ``now_ns`` [ns] into ``sample``, stamped with its
        arrival; False if none arrived since the last poll."""
        self._deliver(now_ns)
        return self._take(sample)


class EncoderSim(_Awaiting):
    """θ2 quantised to ``counts_per_rev`` (an incremental count, floor), taken at ``rate_hz``.

    It counts before the run, the wheel at rest at θ2 = 0: the first poll finds the sample of
    one period before ``start_ns``."""

    __slots__ = ("period_ns", "next_ns", "step")

    def __init__(self, model: EncoderModel, start_ns: int) -> None:
        self.period_ns = max(1, round(1e9 / model.rate_hz))
        self.next_ns = start_ns
        self.step = 2.0 * math.pi / model.counts_per_rev
        self.value = 0.0
        self.stamp_ns = start_ns - self.period_ns
        self.fresh = True

    def tick(self, t_ns: int, theta2: float) -> None:
        self.value = self.step * math.floor(theta2 / self.step)
        self.stamp_ns = t_ns
        self.fresh = True
        self.next_ns = t_ns + self.period_ns

    def poll(self, sample: Sample) -> bool:
        """Put the newest sample into ``sample``; False if none was taken since the last poll."""
        return self._take(sample)


class DriveSim:
    """The torque a drive delivers for a commanded torque [N m] at wheel speed θ̇2 [rad/s].

    Current mode: the command clamped to ``current_limit_a`` × k_t. Voltage mode (``back_emf``):
    V = clamp(R u / k_t, ±supply), I = clamp((V − k_t θ̇2) / R, ±I_max), torque k_t I — the torque
    the controller asked for at standstill, shrinking by k_t² θ̇2 / R as the wheel spins up.
    """

    __slots__ = ("kt", "resistance", "supply_v", "current_limit", "back_emf")

    def __init__(self, model: DriveModel) -> None:
        self.kt = model.torque_constant_nm_per_a
        self.resistance = model.resistance_ohm
        self.supply_v = model.supply_v
        self.current_limit = model.current_limit_a
        self.back_emf = model.back_emf

    def torque(self, command_nm: float, wheel_speed_rad_s: float) -> float:
        kt = self.kt
        if self.back_emf:
            v = command_nm * self.resistance / kt
            s = self.supply_v
            v = s if v > s else -s if v < -s else v
            current = (v - kt * wheel_speed_rad_s) / self.resistance
        else:
            current = command_nm / kt
        lim = self.current_limit
        current = lim if current > lim else -lim if current < -lim else current
        return kt * current
