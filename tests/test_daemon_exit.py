"""The daemon's exit path in-process (``daemon.run`` on the sim drivers, a fake motor): the exit
status and the fault latch when the motor faults or cannot be zeroed, and the running marker
kept when a latch could not be written."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from test_service import Harness

from drivers.base import DriverContext
from drivers.registry import Drivers, build_all
from gpcd.config import Config, from_mapping
from gpcd.runtime import daemon, faultlatch, logs
from gpcd.runtime.paths import PID_FILE, RUNNING_FILE
from sim.drivers import SimEncoder, SimMotor


def make_config(tmp: Path, **sections: Any) -> Config:
    data: dict[str, Any] = {
        "runtime": {"runtime_dir": str(tmp / "run"), "state_dir": str(tmp / "state"),
                    "realtime": {"enabled": False}},
        "sim": {"initial_tilt_deg": 1.0},
    }
    data.update(sections)
    return from_mapping(data, "<test>")


class FlakyMotor(SimMotor):
    """A sim motor that loses its drive after ``fault_after`` writes (a sticky fault, as a lost
    heartbeat is) and knows, as the CAN motor does, whether a zero went out. ``zero_mode`` says
    what a zero after the first does: "ok" (written), "flag" (the write failed: zero_failed),
    "reason" (the write failed and set fault_reason, the base class's default zero_failed)."""

    def __init__(self, inner: SimMotor, fault_after: int, zero_mode: str) -> None:
        super().__init__(inner.rig)
        self.fault_after = fault_after
        self.zero_mode = zero_mode
        self.zeros = 0
        self.unsent_zero = False

    def write(self, torque_nm: float) -> None:
        super().write(torque_nm)
        if self.writes > self.fault_after and self.zero_mode != "reason":
            self.fault_reason = self.fault_reason or "motor heartbeat lost"

    def zero(self) -> None:
        self.zeros += 1
        if self.zeros == 1 or self.zero_mode == "ok":
            super().zero()
        elif self.zero_mode == "flag":
            self.unsent_zero = True
        else:
            self.fault_reason = self.fault_reason or "motor /dev/dac lost: Input/output error"

    @property
    def zero_failed(self) -> bool:
        if self.zero_mode == "reason":
            return super().zero_failed
        return self.unsent_zero


@pytest.fixture
def motor_swap(monkeypatch: pytest.MonkeyPatch) -> Any:
    def install(fault_after: int, zero_mode: str) -> list[FlakyMotor]:
        made: list[FlakyMotor] = []

        def build(ctx: DriverContext) -> Drivers:
            d = build_all(ctx)
            made.append(FlakyMotor(d.motor, fault_after, zero_mode))  # type: ignore[arg-type]
            return Drivers(d.inclinometer, d.encoder, made[-1])

        monkeypatch.setattr(daemon, "build_all", build)
        return made

    logs.configure(open("/dev/null", "w"), json_lines=True)  # noqa: SIM115
    return install


def test_a_sticky_motor_fault_keeps_its_reason_when_the_zero_was_applied(
        tmp_path: Path, motor_swap: Any) -> None:
    """A lost heartbeat is the fault; the zero at stop was written, so the latch keeps the
    heartbeat's reason, not "motor not zeroed"."""
    motor_swap(20, "ok")
    status = daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.4))
    assert status == 3
    assert faultlatch.load(tmp_path / "state") == "motor heartbeat lost"


@pytest.mark.parametrize("mode", ["flag", "reason"])
def test_a_motor_that_cannot_be_zeroed_at_stop_exits_3(tmp_path: Path, motor_swap: Any,
                                                       mode: str) -> None:
    """No fault while running, then the zero at stop fails: exit 3, latched as such."""
    motor_swap(10**9, mode)
    status = daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.3))
    assert status == 3
    assert "motor not zeroed at stop" in (faultlatch.load(tmp_path / "state") or "")


def test_a_failed_zero_after_a_fault_keeps_the_first_reason_too(tmp_path: Path,
                                                                motor_swap: Any) -> None:
    motor_swap(20, "flag")
    assert daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.4)) == 3
    reason = faultlatch.load(tmp_path / "state") or ""
    assert reason.startswith("motor heartbeat lost") and "not zeroed at stop" in reason


def test_a_latch_that_cannot_be_written_keeps_the_running_marker(tmp_path: Path,
                                                                 motor_swap: Any) -> None:
    """The state folder refuses the latch (its temp file's name is taken by a folder): the
    marker stays, so the next start latches the unclean end instead of coming up armed."""
    state = tmp_path / "state"
    (state / "fault.tmp").mkdir(parents=True)
    (state / "fault.tmp" / "x").write_text("")
    motor_swap(20, "ok")
    assert daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.4)) == 3
    assert not (state / "fault.json").exists()
    assert (state / RUNNING_FILE).exists()


def test_a_clean_run_removes_the_marker(tmp_path: Path, motor_swap: Any) -> None:
    motor_swap(10**9, "ok")
    assert daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.3)) == 0
    assert not (tmp_path / "state" / RUNNING_FILE).exists()
    assert faultlatch.load(tmp_path / "state") is None


def test_status_says_dry_run_and_each_drivers_warning(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    h = Harness(tmp_path)
    h.cycles(3)
    status = h.requests.handle({"cmd": "status"})
    assert status["dry_run"] is False
    assert {d["warning"] for d in status["drivers"].values()} == {None}
    monkeypatch.setattr(type(h.drivers.encoder), "warning",
                        property(lambda self: "CAN bus can0 is error-passive"))
    status = json.loads(json.dumps(h.requests.handle({"cmd": "status"})))
    assert status["drivers"]["encoder"]["warning"] == "CAN bus can0 is error-passive"


def test_a_driver_close_that_raises_is_logged_and_the_exit_path_goes_on(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An error out of a sensor's close (a driver bug) does not skip the rest of the shutdown:
    pid file released, marker settled, the error in the log. The motor's zero ran first and went
    out, so it is no failed zero: exit 0, nothing latched."""
    def broken_close(self: Any) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(SimEncoder, "close", broken_close)
    log = tmp_path / "log.jsonl"
    with open(log, "w") as sink:
        logs.configure(sink, json_lines=True)
        status = daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.2))
    logs.configure(open("/dev/null", "w"), json_lines=True)  # noqa: SIM115
    events = [json.loads(line) for line in log.read_text().splitlines()]
    failed = [e for e in events if e["event"] == "drivers close failed"]
    assert len(failed) == 1 and "Input/output error" in failed[0]["error"]
    assert status == 0
    assert faultlatch.load(tmp_path / "state") is None
    assert not (tmp_path / "run" / PID_FILE).exists()
    assert not (tmp_path / "state" / RUNNING_FILE).exists()
    assert events[-1]["event"] == "stopped"


def test_a_loop_that_raises_is_a_latched_fault_zeroed_before_the_closes(
        tmp_path: Path, motor_swap: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """A bug outside the guarded cycle and slack: the fault is latched and on disk, the motor
    zeroed at once (then again by the drivers' exit), exit 3, the marker cleared."""
    made = motor_swap(10**9, "ok")

    class Broken(daemon.Loop):
        def run(self, service: Any, first_deadline_ns: int | None = None) -> None:
            raise RuntimeError("boom")

    monkeypatch.setattr(daemon, "Loop", Broken)
    assert daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.3)) == 3
    assert faultlatch.load(tmp_path / "state") == "internal error: RuntimeError('boom')"
    assert made[0].zeros == 4  # at open, after the failure, first on the way out, drivers exit
    assert not (tmp_path / "state" / RUNNING_FILE).exists()


def test_the_motor_is_zeroed_before_the_telemetry_is_closed(
        tmp_path: Path, motor_swap: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """On the way out the motor's zero (a synchronous drive's SYNC with it) comes first, not
    after a telemetry close that may take its time on a slow card."""
    from gpcd.runtime import telemetry

    made = motor_swap(10**9, "ok")
    order: list[str] = []
    close = telemetry.CsvWriter.close

    def noted_close(self: Any) -> None:
        order.append(f"telemetry close after {made[0].zeros} zeros")
        close(self)

    monkeypatch.setattr(telemetry.CsvWriter, "close", noted_close)
    cfg = make_config(tmp_path, runtime={
        "runtime_dir": str(tmp_path / "run"), "state_dir": str(tmp_path / "state"),
        "realtime": {"enabled": False}, "telemetry": {"path": str(tmp_path / "t.csv")}})
    assert daemon.run(cfg, daemon.Options(duration_s=0.1)) == 0
    assert order == ["telemetry close after 2 zeros"]  # the one at open, the one on the way out


def test_a_fault_raised_in_the_last_slice_is_persisted(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The slack raises after the stop (a plug-in's warning property, say): the fault is on disk
    before the exit reports 3, and the next start finds it."""
    stop_asked = {"yes": False}

    def warning(self: Any) -> str | None:
        if stop_asked["yes"]:
            raise RuntimeError("a plug-in's bug")
        return None

    monkeypatch.setattr(SimEncoder, "warning", property(warning))
    real = daemon.StopRequest.request

    def request(self: Any, why: str) -> None:
        stop_asked["yes"] = True
        real(self, why)

    monkeypatch.setattr(daemon.StopRequest, "request", request)
    logs.configure(open("/dev/null", "w"), json_lines=True)  # noqa: SIM115
    assert daemon.run(make_config(tmp_path), daemon.Options(duration_s=0.1)) == 3
    assert "a plug-in's bug" in (faultlatch.load(tmp_path / "state") or "")


def test_a_reset_whose_latch_cannot_be_cleared_keeps_the_fault(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch
                                                                ) -> None:
    """The disk first: a latch that stays on disk keeps the daemon in its fault, said in one
    line with no Python class name."""
    h = Harness(tmp_path)
    h.supervisor.latch("tilt 40.0 deg beyond 35.0")

    def refuse(state_dir: Path) -> bool:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(faultlatch, "clear", refuse)
    answer = h.requests.handle({"cmd": "reset"})
    assert answer["ok"] is False and "cannot be cleared: Permission denied" in answer["error"]
    assert "PermissionError" not in answer["error"]
    assert h.supervisor.state_name == "fault"


def test_an_internal_error_is_on_disk_before_it_is_logged(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 8 item 21's order for a bug in the cycle too: a log line that stalls or a watchdog
    abort while it is written must find the real reason in the latch, not an unclean end."""
    h = Harness(tmp_path)
    seen: list[str | None] = []

    class Probe:
        def __getattr__(self, level: str) -> Any:
            def record(event: str, **fields: Any) -> None:
                if event == "internal error":
                    seen.append(faultlatch.load(h.state_dir))
            return record

    h.service.scheduler.log = Probe()
    h.service.scheduler.changes.log = Probe()
    h.cycles(3)

    def broken(wake_ns: int) -> None:
        raise RuntimeError("a bug in the step")

    monkeypatch.setattr(h.service.control.work, "control", broken)
    h.cycles(1)
    assert seen and "a bug in the step" in (seen[0] or "")
