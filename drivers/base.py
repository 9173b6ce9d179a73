"""The three driver roles: inclinometer, wheel encoder, motor output (DESIGN.md §Layout).

The loop calls ``poll()`` and ``write()`` once per control cycle. They never block and never raise
in the loop: a driver that loses its device sets :attr:`Driver.fault_reason`, which the loop
latches as a safety fault (zero torque). ``poll()`` is the sensors' template method (the fault
guard, the stamp, the count) over each driver's ``_read()``; a condition short of a fault is the
driver's :attr:`Driver.warning`. A driver sees of the config only its :class:`DriverContext`.
Lifecycle as in ros2_control: the constructor parses options and does no I/O, :meth:`Driver.open`
acquires the device, :meth:`Driver.close` releases it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar

from gpcd.errors import GpcdError

if TYPE_CHECKING:
    from gpcd.configreader import Section
    from gpcd.model import PlantModel

D = TypeVar("D", bound="Driver")

Clock = Callable[[], int]
"""A monotonic clock in integer nanoseconds: ``time.monotonic_ns`` or a virtual clock."""


class DriverError(GpcdError):
    """A device that cannot be opened or used: a runtime failure (exit status 1)."""


class Sample:
    """A driver's newest valid reading: ``value`` [rad] stamped on arrival, ``stamp_ns``.

    Each driver owns one and updates it in place, so polling creates no objects.
    """

    __slots__ = ("value", "stamp_ns")

    def __init__(self) -> None:
        self.value = 0.0
        self.stamp_ns = 0


ROLES = ("inclinometer", "encoder", "motor")
"""The three roles, in the order they are built and opened."""


class MotorSettings(Protocol):
    """The command chain of the config's ``motor:`` section (``gpcd.config.MotorConfig``)."""

    @property
    def torque_per_volt(self) -> float:
        """[N m / V] at the drive's command input."""

    @property
    def voltage_limit(self) -> float:
        """[V] the largest command."""

    @property
    def sign(self) -> int:
        """+1 or −1: the direction of positive torque at the wheel."""

    @property
    def torque_limit_nm(self) -> float:
        """[N m] torque_per_volt × voltage_limit."""


class DriverSpec(Protocol):
    """One role's ``drivers.<role>`` section as read by the config (``gpcd.config.DriverSpec``)."""

    @property
    def kind(self) -> str: ...

    @property
    def options(self) -> Mapping[str, Any]:
        """The section's keys but ``kind``, checked by the driver."""

    @property
    def key(self) -> str:
        """The dotted key of the section (``drivers.encoder``), for error messages."""


class ConfigLike(Protocol):
    """The parts of ``gpcd.config.Config`` that :meth:`DriverContext.from_config` reads."""

    @property
    def source(self) -> str: ...

    @property
    def sim_plant(self) -> PlantModel: ...

    @property
    def motor(self) -> MotorSettings: ...

    @property
    def sim(self) -> Any: ...

    @property
    def drivers(self) -> Any:
        """Has ``spec(role) -> DriverSpec``."""


class TrueState(Protocol):
    """The true state of a simulated plant, for the telemetry's ``*_true`` columns."""

    @property
    def theta1(self) -> float: ...  # [rad]

    @property
    def theta1_dot(self) -> float: ...  # [rad/s]

    @property
    def theta2_dot(self) -> float: ...  # [rad/s]


@dataclass
class DriverContext:
    """What a driver may use when built, and nothing of the config beyond it.

    ``specs`` are the three roles' sections (a CAN motor built alone looks up whether the
    encoder produces SYNC); ``sim`` the config's ``sim:`` section and ``plant`` the plant it
    simulates (``sim.plant``, else ``plant``), read by the sim drivers only; ``shared`` holds
    state of a family of drivers (the sim drivers' one plant, the CAN drivers' links)."""

    clock: Clock
    motor: MotorSettings
    source: str
    specs: Mapping[str, DriverSpec]
    plant: PlantModel
    sim: Any
    shared: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_config(cls, config: ConfigLike, clock: Clock,
                    shared: dict[str, Any] | None = None) -> DriverContext:
        """The context of ``config``'s drivers on ``clock`` (``shared`` to share it further)."""
        return cls(clock=clock, motor=config.motor, source=config.source,
                   specs={role: config.drivers.spec(role) for role in ROLES},
                   plant=config.sim_plant, sim=config.sim,
                   shared={} if shared is None else shared)


class Driver(ABC):
    """Common lifecycle and counters of every role."""

    role: ClassVar[str]
    fault_reason: str | None = None
    """Set by the driver when its device is lost or misbehaves; the loop latches it as a fault."""
    bad_bytes: int = 0
    """Bytes or messages received and rejected (bad checksum, garbage, wrong length)."""

    @property
    def warning(self) -> str | None:
        """A condition worth an operator's eye that is not (yet) a fault, while it lasts (a CAN
        bus gone error-passive); shown by ``gpcd status``."""
        return None

    @classmethod
    @abstractmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> Driver:
        """Build from the role's config mapping (``kind`` already read); no I/O."""

    def open(self) -> None:  # noqa: B027 - a driver without a device has nothing to open
        """Acquire the device. Raises :class:`DriverError` with a one-line reason."""

    def close(self) -> None:  # noqa: B027
        """Release the device; safe to call twice."""

    def counters(self) -> dict[str, int]:
        """Counters for status and telemetry (samples, bad bytes, …)."""
        return {}

    def __enter__(self: D) -> D:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


NOTHING = -1
"""What :meth:`Sensor._read` returns when nothing new arrived (no clock reads below 0)."""


class Sensor(Driver):
    """A role that reads an angle: the loop's :meth:`poll`, a driver's :meth:`_read`.

    As python-can's ``BusABC.recv`` → ``_recv_internal``: :meth:`poll` guards against a fault
    (a faulted driver returns None without touching its device), stamps the sample and counts
    it; a driver writes only :meth:`_read`, what it reads from its device.
    """

    def __init__(self) -> None:
        self.sample = Sample()
        self.samples = 0

    def poll(self) -> Sample | None:
        """The newest valid reading since the last poll, or None when nothing new arrived (or
        the driver is faulted). The same :class:`Sample` every time, updated in place."""
        if self.fault_reason is not None:
            return None
        s = self.sample
        stamp_ns = self._read(s)
        if stamp_ns == NOTHING:
            return None
        s.stamp_ns = stamp_ns
        self.samples += 1
        return s

    @abstractmethod
    def _read(self, sample: Sample) -> int:
        """Read the device without waiting and write the newest valid reading to
        ``sample.value`` [rad], in place; return when it was taken [ns, on the loop's clock],
        or :data:`NOTHING` when nothing new arrived. Sets :attr:`fault_reason`, never raises."""

    def counters(self) -> dict[str, int]:
        return {"samples": self.samples}


class Inclinometer(Sensor):
    """The body angle θ1 [rad] from the vertical."""

    role = "inclinometer"

    @property
    def truth(self) -> TrueState | None:
        """The true state behind the readings where a simulated plant knows it (``kind: sim``);
        None on a real rig. The telemetry has true-state columns only when this is not None."""
        return None


class WheelEncoder(Sensor):
    """The wheel angle θ2 [rad] relative to the body, unwrapped."""

    role = "encoder"


class MotorOutput(Driver):
    """The wheel torque command C2 [N m]."""

    role = "motor"

    @abstractmethod
    def write(self, torque_nm: float) -> None:
        """Command ``torque_nm``; the driver applies ``motor.sign`` and its own scaling."""

    def zero(self) -> None:
        """Command zero torque: every exit path calls this."""
        self.write(0.0)

    @property
    def zero_failed(self) -> bool:
        """The last :meth:`zero` may not have reached the device, so the torque may not be 0.

        Drivers report a failed write as their :attr:`fault_reason`; without finer knowledge
        any fault may be one. A driver whose faults can also be something else (a CAN drive's
        lost heartbeat, after which the zero still went out) overrides this with what it knows.
        """
        return self.fault_reason is not None
