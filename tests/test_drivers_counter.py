"""``kind: counter`` encoder on a temporary folder laid out like /sys/bus/counter."""

from __future__ import annotations

import errno
import math
import os
from pathlib import Path

import pytest
from drivertools import make

from drivers.base import DriverError
from drivers.counter import CounterEncoder
from gpcd.configreader import ConfigError
from gpcd.runtime.clock import VirtualClock


def counter_dir(tmp_path: Path, count: int, ceiling: int | None = 65535, floor: int | None = None,
                mode: str | None = "normal") -> Path:
    d = tmp_path / "counter0" / "count0"
    d.mkdir(parents=True)
    (d / "count").write_text(f"{count}\n")
    if ceiling is not None:
        (d / "ceiling").write_text(f"{ceiling}\n")
    if floor is not None:
        (d / "floor").write_text(f"{floor}\n")
    if mode is not None:
        (d / "count_mode").write_text(f"{mode}\n")
    return d / "count"


def set_count(path: Path, count: int) -> None:
    """As the kernel shows it: the whole file is the count and a newline."""
    path.write_text(f"{count}\n")


def encoder(path: Path, clock: VirtualClock | None = None, **options: object) -> CounterEncoder:
    drv = make("encoder", "counter", {"path": str(path), "counts_per_rev": 2000, **options},
               clock=clock)
    assert isinstance(drv, CounterEncoder)
    return drv


def test_reads_and_stamps_every_poll(tmp_path: Path) -> None:
    path = counter_dir(tmp_path, 500)
    clock = VirtualClock(123)
    with encoder(path, clock) as drv:
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(500 * 2 * math.pi / 2000)
        assert s.stamp_ns == 123
        set_count(path, 1500)  # the driver's kept descriptor sees the new count
        clock.advance(10)
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(1500 * 2 * math.pi / 2000)
        assert s.stamp_ns == 133


@pytest.mark.parametrize("floor,ceiling", [(0, 255), (0, 65535), (0, 2**32 - 1), (0, 4999),
                                           (100, 1098), (0, 6)])
def test_wraps_at_the_sibling_ceiling_and_floor(tmp_path: Path, floor: int, ceiling: int) -> None:
    period = ceiling - floor + 1
    start = ceiling - 1
    path = counter_dir(tmp_path, start, ceiling=ceiling, floor=floor if floor else None)
    with encoder(path, sign=-1) as drv:
        first = drv.poll()
        assert first is not None
        base = first.value
        true = start
        step = max(1, period // 3)
        for _ in range(9):  # up through the ceiling three times, then back down
            true += step
            set_count(path, floor + (true - floor) % period)
            s = drv.poll()
            assert s is not None
            assert s.value - base == pytest.approx(-(true - start) * 2 * math.pi / 2000)
        for _ in range(12):
            true -= step
            set_count(path, floor + (true - floor) % period)
            s = drv.poll()
            assert s is not None
            assert s.value - base == pytest.approx(-(true - start) * 2 * math.pi / 2000)


def test_configured_ceiling_overrides_and_is_needed_when_absent(tmp_path: Path) -> None:
    path = counter_dir(tmp_path, 250, ceiling=None)
    with pytest.raises(DriverError, match="ceiling"):
        encoder(path).open()
    with encoder(path, ceiling=255) as drv:
        assert drv.poll() is not None
        set_count(path, 5)  # 250 → 5 across the 8-bit wrap is +11 counts
        s = drv.poll()
        assert s is not None and s.value == pytest.approx(261 * 2 * math.pi / 2000)


@pytest.mark.parametrize("mode", ["range limit", "non-recycle"])
def test_pinned_at_a_limit_is_a_fault(tmp_path: Path, mode: str) -> None:
    path = counter_dir(tmp_path, 30000, ceiling=60000, mode=mode)
    with encoder(path) as drv:
        s = drv.poll()
        assert s is not None
        set_count(path, 59000)
        s = drv.poll()  # no wrap: 29000 counts of motion, not −31001
        assert s is not None and s.value == pytest.approx(59000 * 2 * math.pi / 2000)
        set_count(path, 60000)
        assert drv.poll() is None
        assert drv.fault_reason is not None and "pinned" in drv.fault_reason
        assert mode in drv.fault_reason


def test_count_mode_is_checked_against_the_kernels_list(tmp_path: Path) -> None:
    path = counter_dir(tmp_path, 30000, ceiling=60000, mode="modulo-n")
    with pytest.raises(ConfigError) as info:
        encoder(path, count_mode="range-limit")  # a typo would lose the pinned-at-limit fault
    assert info.value.key == "drivers.encoder.count_mode"
    with encoder(path, count_mode="range limit") as drv:  # the config overrides the file
        set_count(path, 60000)
        assert drv.poll() is None and drv.fault_reason is not None
    with encoder(path) as drv:  # modulo-n wraps
        assert drv.poll() is not None and drv.limited is False
    (path.parent / "count_mode").write_text("range_limit\n")
    with pytest.raises(DriverError, match="count_mode holds 'range_limit'.*drivers.encoder"):
        encoder(path).open()
    (path.parent / "count_mode").write_text("hardware retriggerable one-shot\n")
    with encoder(path) as drv:
        assert drv.count_mode == "hardware retriggerable one-shot"


def test_unparsable_count_is_bad_bytes_not_a_sample(tmp_path: Path) -> None:
    path = counter_dir(tmp_path, 10)
    with encoder(path) as drv:
        path.write_text("")
        assert drv.poll() is None
        path.write_text("12x\n")
        assert drv.poll() is None
        assert drv.bad_bytes == 1 + 4
        assert drv.fault_reason is None
        set_count(path, 11)
        assert drv.poll() is not None


def test_one_pread_per_poll(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = counter_dir(tmp_path, 10)
    calls: list[int] = []
    real = os.pread

    def counting(fd: int, n: int, offset: int) -> bytes:
        calls.append(fd)
        return real(fd, n, offset)

    with encoder(path) as drv:
        monkeypatch.setattr(os, "pread", counting)
        for _ in range(5):
            drv.poll()
        assert len(calls) == 5 and set(calls) == {drv.fd}


@pytest.mark.parametrize("code", [errno.ENODEV, errno.EIO])
def test_removed_device_is_a_fault(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   code: int) -> None:
    """sysfs answers a read on a removed device's open attribute with ENODEV (kernfs deactivates
    it); a temporary file cannot, so the read is made to fail as the kernel's does."""
    path = counter_dir(tmp_path, 10)
    with encoder(path) as drv:
        assert drv.poll() is not None

        def gone(fd: int, n: int, offset: int) -> bytes:
            raise OSError(code, os.strerror(code))

        monkeypatch.setattr(os, "pread", gone)
        assert drv.poll() is None
        assert drv.fault_reason is not None and str(path) in drv.fault_reason
        assert os.strerror(code) in drv.fault_reason


def test_open_failures_and_option_errors(tmp_path: Path) -> None:
    with pytest.raises(DriverError, match="nowhere"):
        encoder(tmp_path / "nowhere" / "count", ceiling=10).open()
    with pytest.raises(ConfigError) as info:
        encoder(tmp_path / "count", ceiling=5, floor=5)
    assert info.value.key == "drivers.encoder.ceiling"
    with pytest.raises(ConfigError) as info:
        encoder(tmp_path / "count", counts_per_rev=0)
    assert info.value.key == "drivers.encoder.counts_per_rev"
    with pytest.raises(ConfigError) as info:
        encoder(tmp_path / "count", cpr=4)
    assert info.value.key == "drivers.encoder.cpr"
