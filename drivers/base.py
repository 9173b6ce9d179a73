"""The three driver roles: inclinometer, wheel encoder, motor output (DESIGN.md §Layout).

The loop calls ``poll()`` and ``write()`` once per control cycle. They never block and never raise
in the loop: a driver that loses its device sets :attr:`Driver.fault_reason`, which the loop
latches as a safety fault (zero torque). Lifecycle as in ros2_control: the constructor parses
options and does no I/O, :meth:`Driver.open` acquires the device, :meth:`Driver.close` releases it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, TypeVar

if TYPE_CHECKING:
    from gpcd.config import Config
    from gpcd.configreader import Section

D = TypeVar("D", bound="Driver")

Clock = Callable[[], int]
"""A monotonic clock in integer nanoseconds: ``time.monotonic_ns`` or a virtual clock."""


class DriverError(Exception):
    """A device that cannot be opened or used: a runtime failure (exit status 1)."""


class Sample:
    """A driver's newest valid reading: ``value`` [rad] stamped on arrival, ``stamp_ns``.

    Each driver owns one and updates it in place, so polling creates no objects.
    """

    __slots__ = ("value", "stamp_ns")

    def __init__(self) -> None:
        self.value = 0.0
        self.stamp_ns = 0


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
    """What a driver may use when built: the whole config, the clock, and state shared by a
    family of drivers (the sim drivers share one plant through it)."""

    config: Config
    clock: Clock
    shared: dict[str, Any] = field(default_factory=dict)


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


class Inclinometer(Driver):
    """The body angle θ1 [rad] from the vertical."""

    role = "inclinometer"

    @property
    def truth(self) -> TrueState | None:
        """The true state behind the readings where a simulated plant knows it (``kind: sim``);
        None on a real rig. The telemetry has true-state columns only when this is not None."""
        return None

    @abstractmethod
    def poll(self) -> Sample | None:
        """The newest valid angle since the last poll, or None when nothing new arrived."""


class WheelEncoder(Driver):
    """The wheel angle θ2 [rad] relative to the body, unwrapped."""

    role = "encoder"

    @abstractmethod
    def poll(self) -> Sample | None:
        """The newest unwrapped wheel angle since the last poll, or None when nothing new."""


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
