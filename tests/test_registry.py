"""drivers.registry.Drivers.opened: open in order, zero the motor, close in reverse, every step
attempted on the way out."""

from __future__ import annotations

import pytest

from drivers.base import DriverError
from drivers.registry import Drivers


class _Fake:
    def __init__(self, name: str, log: list[str], fail_open: bool = False,
                 fail_close: bool = False) -> None:
        self.name, self.log, self.fail_open, self.fail_close = name, log, fail_open, fail_close

    def open(self) -> None:
        if self.fail_open:
            raise DriverError(f"{self.name} will not open")
        self.log.append(f"open {self.name}")

    def close(self) -> None:
        self.log.append(f"close {self.name}")
        if self.fail_close:
            raise DriverError(f"{self.name} will not close")

    def zero(self) -> None:
        self.log.append(f"zero {self.name}")


def _drivers(log: list[str], **fail: str) -> Drivers:
    def make(name: str) -> _Fake:
        return _Fake(name, log, fail_open=fail.get("open") == name,
                     fail_close=fail.get("close") == name)
    return Drivers(make("inclinometer"), make("encoder"), make("motor"))  # type: ignore[arg-type]


def test_opened_zeroes_at_both_ends_and_closes_in_reverse() -> None:
    log: list[str] = []
    with _drivers(log).opened():
        log.append("run")
    assert log == ["open inclinometer", "open encoder", "open motor", "zero motor", "run",
                   "zero motor", "close motor", "close encoder", "close inclinometer"]


def test_a_failed_open_closes_only_what_was_opened() -> None:
    log: list[str] = []
    with pytest.raises(DriverError, match="encoder will not open"), _drivers(
            log, open="encoder").opened():
        log.append("run")
    assert log == ["open inclinometer", "close inclinometer"]


def test_an_exception_inside_still_zeroes_and_a_failed_close_does_not_stop_the_others() -> None:
    log: list[str] = []
    with pytest.raises(DriverError), _drivers(log, close="motor").opened():
        raise RuntimeError("the loop broke")
    assert log[-4:] == ["zero motor", "close motor", "close encoder", "close inclinometer"]
