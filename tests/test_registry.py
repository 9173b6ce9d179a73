"""drivers.registry: ``opened`` (open in order, zero the motor, close in reverse, every step
attempted on the way out), the template ``poll``, the context, and the kinds: unknown ones and
broken plug-ins refused as one line."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import pytest

from drivers.base import NOTHING, DriverContext, DriverError, Sample, WheelEncoder
from drivers.registry import ENTRY_POINT_GROUP, Drivers, build, known_kinds, opened
from gpcd.config import Config, DriverSpec, parse
from gpcd.configreader import ConfigError, Section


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


# --- the template poll() -------------------------------------------------------------------------

class _Scripted(WheelEncoder):
    """Reads whatever the test put in ``script``: a (value, stamp) or NOTHING."""

    def __init__(self) -> None:
        super().__init__()
        self.script: tuple[float, int] | int = NOTHING
        self.reads = 0

    @classmethod
    def from_options(cls, options: Section, ctx: DriverContext) -> _Scripted:
        return cls()

    def _read(self, sample: Sample) -> int:
        self.reads += 1
        if self.script == NOTHING:
            return NOTHING
        value, stamp = self.script  # type: ignore[misc]
        sample.value = value
        return stamp  # type: ignore[no-any-return]


def test_poll_stamps_and_counts_what_read_returns() -> None:
    drv = _Scripted()
    assert drv.poll() is None and drv.counters() == {"samples": 0}
    drv.script = (1.5, 0)  # a stamp of 0 (a virtual clock's start) is a reading
    s = drv.poll()
    assert s is drv.sample and s.value == 1.5 and s.stamp_ns == 0
    drv.script = (2.5, 7_000)
    assert drv.poll() is s and (s.value, s.stamp_ns) == (2.5, 7_000)
    assert drv.counters() == {"samples": 2}


def test_a_faulted_driver_does_not_touch_its_device() -> None:
    drv = _Scripted()
    drv.script = (1.0, 5)
    drv.fault_reason = "lost"
    assert drv.poll() is None
    assert drv.reads == 0 and drv.samples == 0


# --- one motor alone ----------------------------------------------------------------------------

def test_opened_with_a_motor_alone() -> None:
    log: list[str] = []
    motor = _Fake("motor", log)
    with opened(motor=motor) as m:  # type: ignore[arg-type]
        assert m is motor
        log.append("run")
    assert log == ["open motor", "zero motor", "run", "zero motor", "close motor"]


# --- the context and the kinds ------------------------------------------------------------------

def test_the_context_carries_what_drivers_use_not_the_config() -> None:
    config = parse("motor: {sign: -1}\n", "rig.yaml")
    ctx = DriverContext.from_config(config, lambda: 0)
    assert ctx.motor.sign == -1 and ctx.source == "rig.yaml"
    assert ctx.specs["encoder"] is config.drivers.encoder
    assert ctx.sim is config.sim and ctx.plant is config.plant
    assert not hasattr(ctx, "config")


def _spec(role: str, kind: str) -> DriverSpec:
    return DriverSpec(kind, {}, key=f"drivers.{role}")


def test_an_unknown_kind_is_refused_by_its_dotted_key() -> None:
    ctx = DriverContext.from_config(Config(source="rig.yaml"), lambda: 0)
    with pytest.raises(ConfigError) as err:
        build(_spec("encoder", "optical"), "encoder", ctx)
    assert err.value.key == "drivers.encoder.kind"
    assert str(err.value) == ("rig.yaml: drivers.encoder.kind: must be one of sim, counter, can, "
                              "not 'optical'")


def _fake_plugins(monkeypatch: pytest.MonkeyPatch, **targets: str) -> None:
    """The installed entry points are ``<role>.<kind> = <target>`` of group gpcd.drivers only
    (``role_kind=target``)."""
    eps = [metadata.EntryPoint(name.replace("_", ".", 1), target, ENTRY_POINT_GROUP)
           for name, target in targets.items()]

    def entry_points(*, group: str) -> list[metadata.EntryPoint]:
        return eps if group == ENTRY_POINT_GROUP else []

    monkeypatch.setattr(metadata, "entry_points", entry_points)


def test_a_plugin_kind_is_built(monkeypatch: pytest.MonkeyPatch) -> None:
    _fake_plugins(monkeypatch, encoder_scripted=f"{__name__}:_Scripted")
    assert "scripted" in known_kinds("encoder")
    ctx = DriverContext.from_config(Config(), lambda: 0)
    assert isinstance(build(_spec("encoder", "scripted"), "encoder", ctx), _Scripted)


@pytest.mark.parametrize(("target", "reason"), [
    ("gpcd_no_such_package.enc:Encoder",
     "cannot be loaded: ModuleNotFoundError: No module named 'gpcd_no_such_package'"),
    (f"{__name__}:_Fake", "is not a subclass of drivers.base.WheelEncoder"),
    (f"{__name__}:no_such_name", "cannot be loaded: AttributeError"),
])
def test_a_broken_plugin_is_one_line_naming_its_entry_point(
        monkeypatch: pytest.MonkeyPatch, target: str, reason: str) -> None:
    _fake_plugins(monkeypatch, encoder_broken=target)
    ctx = DriverContext.from_config(Config(source="rig.yaml"), lambda: 0)
    with pytest.raises(ConfigError) as err:
        build(_spec("encoder", "broken"), "encoder", ctx)
    text = str(err.value)
    assert "\n" not in text and err.value.__cause__ is None
    assert text.startswith(f"rig.yaml: drivers.encoder.kind: plug-in encoder.broken = '{target}'")
    assert reason in text


def test_a_broken_plugin_exits_2_with_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from gpcd.cli import main as gpcd_main

    _fake_plugins(monkeypatch, motor_broken="gpcd_no_such_package.drive:Motor")
    config = tmp_path / "rig.yaml"
    config.write_text("drivers:\n  inclinometer: {kind: sim}\n  encoder: {kind: sim}\n"
                      "  motor: {kind: broken}\n  allow_mixed: true\n"
                      f"runtime: {{runtime_dir: {tmp_path / 'run'}, state_dir: "
                      f"{tmp_path / 'state'}}}\n")
    assert gpcd_main(["zero", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "drivers.motor.kind: plug-in motor.broken" in err and "gpcd_no_such_package" in err
