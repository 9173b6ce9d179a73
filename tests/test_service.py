"""The daemon's cycle and slack on a virtual clock: arming, every fault at zero torque within one
cycle, the fault latch on disk, stop as a last zero-torque cycle, control requests, allocation."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import pytest

from drivers.base import NOTHING, DriverContext, Inclinometer, Sample
from drivers.registry import Drivers, build_all
from gpcd.config import Config, from_mapping
from gpcd.gain import gain_for
from gpcd.runtime import faultlatch
from gpcd.runtime.clock import VirtualClock
from gpcd.runtime.cycle import wire
from gpcd.runtime.loop import Loop, LoopStats
from gpcd.runtime.service import DaemonService, build_service
from gpcd.runtime.telemetry import BASE_COLUMNS, TRUTH_COLUMNS
from gpcd.safety import Supervisor

PERIOD_NS = 10_000_000


def make_config(**sections: Any) -> Config:
    data: dict[str, Any] = {"sim": {"initial_tilt_deg": 3.0}}
    data.update(sections)
    return from_mapping(data, "<test>")


class Harness:
    """The daemon's service on sim drivers and a virtual clock, stepped one cycle at a time."""

    def __init__(self, tmp: Path, config: Config | None = None, *, armed: bool = True,
                 latched: str | None = None) -> None:
        self.config = config or make_config()
        self.clock = VirtualClock(1_000_000_000)
        self.drivers = build_all(DriverContext.from_config(self.config, self.clock))
        self.stats = LoopStats(PERIOD_NS)
        self.supervisor = Supervisor(armed=armed, fault_reason=latched)
        self.state_dir = tmp / "state"
        self.service = build_service(
            self.config, self.drivers, self.supervisor, self.clock,
            gain=gain_for(self.config), telemetry_path=tmp / "telemetry.csv", socket_path=None,
            state_dir=self.state_dir, stats=self.stats)
        assert self.service.writer is not None
        self.writer = self.service.writer
        self.requests = self.service.requests
        self.index = 0
        self.deadline = self.clock() + PERIOD_NS
        self.running = True

    def cycles(self, n: int) -> None:
        for _ in range(n):
            if not self.running:
                return
            self.clock.sleep_until(self.deadline)
            self.service.cycle(self.index, self.deadline, self.clock())
            self.index += 1
            self.deadline += PERIOD_NS
            self.running = self.service.slack(self.deadline)

    @property
    def torque(self) -> float:
        return self.drivers.motor.rig.plant.torque_nm  # type: ignore[attr-defined]

    def rows(self) -> list[list[str]]:
        self.writer.close()  # writes what is pending
        lines = (self.writer.path).read_text().splitlines()
        return [line.split(",") for line in lines[1:]]


def test_auto_armed_sim_engages_and_balances(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.cycles(300)
    assert h.supervisor.state_name == "running"
    assert abs(math.degrees(h.drivers.inclinometer.truth.theta1)) < 0.05  # type: ignore[attr-defined]


def test_manual_arming_waits_for_arm_then_engages(tmp_path: Path) -> None:
    h = Harness(tmp_path, make_config(safety={"arming": "manual"}, sim={"initial_tilt_deg": 1}),
                armed=False)
    h.cycles(5)
    assert h.supervisor.state_name == "disarmed" and h.torque == 0.0
    assert h.requests.handle({"cmd": "arm"}) == {"ok": True, "state": "idle"}
    h.cycles(1)
    assert h.supervisor.state_name == "running" and h.torque != 0.0


def test_idle_does_not_engage_outside_the_window(tmp_path: Path) -> None:
    cfg = make_config(safety={"arming": "manual", "engage_tilt_deg": 2},
                      sim={"initial_tilt_deg": 5})
    h = Harness(tmp_path, cfg, armed=True)
    h.cycles(3)
    assert h.supervisor.state_name == "idle" and h.torque == 0.0


class Faulty:
    """Wraps a sensor: goes silent, reports NaN, or loses its device, on demand."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.mode = "ok"
        self.sample = Sample()
        self.bad_bytes = 0

    @property
    def fault_reason(self) -> str | None:
        return "device vanished" if self.mode == "vanish" else None

    @property
    def truth(self) -> Any:
        return self.inner.truth

    def poll(self) -> Sample | None:
        s = self.inner.poll()
        if self.mode in ("silent", "vanish"):
            return None
        if self.mode == "nan" and s is not None:
            self.sample.value, self.sample.stamp_ns = math.nan, s.stamp_ns
            return self.sample
        return s

    def counters(self) -> dict[str, int]:
        return {}


@pytest.mark.parametrize("mode,reason", [
    ("silent", "inclinometer silent"),
    ("nan", "non-finite"),
    ("vanish", "device vanished"),
])
def test_sensor_faults_zero_the_torque_within_one_cycle(tmp_path: Path, mode: str,
                                                         reason: str) -> None:
    h = Harness(tmp_path)
    faulty = Faulty(h.drivers.inclinometer)
    h.drivers = Drivers(faulty, h.drivers.encoder, h.drivers.motor)  # type: ignore[arg-type]
    h.service.control.work.inclinometer = faulty  # type: ignore[assignment]
    h.cycles(50)
    assert h.supervisor.state_name == "running" and h.torque != 0.0
    faulty.mode = mode
    timeout_cycles = 1 if mode != "silent" else 5 + 1  # 50 ms timeout at 10 ms
    h.cycles(timeout_cycles)
    assert h.supervisor.state_name == "fault"
    assert reason in (h.supervisor.fault_reason or "")
    assert h.torque == 0.0
    # the fault is on disk for the next start
    assert reason in (faultlatch.load(h.state_dir) or "")


def first_fault(rows: list[list[str]]) -> int:
    return next(i for i, r in enumerate(rows) if r[10] == "fault")


def test_tilt_fault_zeroes_the_torque_in_the_cycle_that_sees_it(tmp_path: Path) -> None:
    h = Harness(tmp_path, make_config(safety={"max_tilt_deg": 4.0, "engage_tilt_deg": 3.5}))
    h.cycles(5)
    assert h.supervisor.state_name == "running" and h.torque != 0.0
    h.drivers.inclinometer.truth.theta1 = math.radians(4.5)  # type: ignore[attr-defined]
    h.cycles(1)
    assert h.supervisor.state_name == "fault" and "tilt" in (h.supervisor.fault_reason or "")
    assert h.torque == 0.0
    rows = h.rows()
    assert first_fault(rows) == 5 and float(rows[5][6]) == 0.0 and rows[4][10] == "running"


def test_wheel_speed_fault_zeroes_the_torque_in_the_cycle_that_sees_it(tmp_path: Path) -> None:
    h = Harness(tmp_path, make_config(safety={"max_wheel_speed_rad_s": 50}))
    h.cycles(30)  # from 3° the wheel spins up past 50 rad/s within a few cycles
    assert "wheel speed" in (h.supervisor.fault_reason or "")
    rows = h.rows()
    i = first_fault(rows)
    assert i > 0 and rows[i - 1][10] == "running" and float(rows[i - 1][6]) != 0.0
    assert float(rows[i][6]) == 0.0 and abs(float(rows[i][5])) > 50.0


class Raising:
    """Wraps the encoder: raises from poll() on demand (a driver bug)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.broken = False
        self.fault_reason = None
        self.bad_bytes = 0

    def poll(self) -> Sample | None:
        if self.broken:
            raise OSError(5, "Input/output error")
        return self.inner.poll()

    def counters(self) -> dict[str, int]:
        return {}


def test_an_exception_in_the_cycle_is_a_fault_at_zero_and_the_loop_goes_on(
        tmp_path: Path) -> None:
    h = Harness(tmp_path)
    raising = Raising(h.drivers.encoder)
    h.service.control.work.encoder = raising  # type: ignore[assignment]
    h.cycles(20)
    assert h.supervisor.state_name == "running" and h.torque != 0.0
    raising.broken = True
    h.cycles(1)
    assert h.supervisor.state_name == "fault" and "OSError" in (h.supervisor.fault_reason or "")
    assert h.torque == 0.0
    assert "internal error" in (faultlatch.load(h.state_dir) or "")
    h.cycles(5)  # still cycling and answering, at zero torque
    assert h.running and h.requests.handle({"cmd": "status"})["state"] == "fault"
    rows = h.rows()
    assert [int(r[0]) for r in rows] == list(range(26)) and float(rows[20][6]) == 0.0


def test_a_telemetry_disk_error_stops_the_telemetry_not_the_balancing(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.writer._file.close()
    h.writer._file = open("/dev/full", "w", buffering=1)  # every write: ENOSPC
    h.cycles(50)
    assert h.running and h.supervisor.state_name == "running"
    assert h.writer.error == "ENOSPC"  # the file is stopped, not the balancing


def test_a_stall_as_long_as_the_sensor_timeout_is_a_fault(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.cycles(2)
    h.service.on_overrun(1, 4)  # 40 ms of missed deadlines: under the 50 ms timeout
    assert h.supervisor.state_name == "running"
    h.service.on_overrun(1, 5)
    assert h.supervisor.fault_reason == "the loop stalled for 5 periods"


def test_overruns_in_a_row_latch_a_fault(tmp_path: Path) -> None:
    h = Harness(tmp_path, make_config(safety={"max_overruns": 3}))
    h.cycles(2)
    for n in range(1, 4):
        h.service.on_overrun(n, 1)
    assert h.supervisor.state_name == "running"
    h.service.on_overrun(4, 1)
    h.cycles(1)
    assert h.supervisor.fault_reason == "4 overruns in a row" and h.torque == 0.0


def test_reset_clears_the_latch_and_disarms(tmp_path: Path) -> None:
    faultlatch.persist(tmp_path / "state", "tilt")
    h = Harness(tmp_path, latched="latched from an earlier run: tilt")
    h.cycles(3)
    assert h.supervisor.state_name == "fault" and h.torque == 0.0
    assert h.requests.handle({"cmd": "arm"})["ok"] is False
    assert h.requests.handle({"cmd": "reset"}) == {"ok": True, "state": "disarmed"}
    assert faultlatch.load(tmp_path / "state") is None
    assert h.requests.handle({"cmd": "reset"}) == {"ok": True, "state": "disarmed",
                                                   "changed": False}
    assert h.requests.handle({"cmd": "arm"}) == {"ok": True, "state": "idle"}


def test_stop_is_a_last_real_cycle_at_zero_and_no_row_is_lost(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.cycles(120)
    h.service.control.stop.request("test")
    h.cycles(10)
    assert not h.running
    assert h.torque == 0.0
    rows = h.rows()
    assert [int(r[0]) for r in rows] == list(range(121))
    assert rows[-1][10] == "stopping" and float(rows[-1][6]) == 0.0 and float(rows[-1][7]) == 0.0
    assert all(r[10] == "running" for r in rows[:-1])
    t = [float(r[1]) for r in rows]
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.2)


def test_status_has_the_contract_fields(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.cycles(10)
    status = h.requests.handle({"cmd": "status"})
    for key in ("state", "fault_reason", "cycles", "overruns", "wake_latency_us", "theta1_deg",
                "uptime_s", "drivers"):
        assert key in status
    assert set(status["wake_latency_us"]) == {"p50", "p99", "max"}
    assert set(status["drivers"]) == {"inclinometer", "encoder", "motor"}
    assert h.requests.handle({"cmd": "bogus"})["ok"] is False


def quiet_service(cfg: Config, drivers: Drivers, clock: VirtualClock,
                  stats: LoopStats) -> DaemonService:
    """The service without telemetry file, socket or state folder."""
    return build_service(cfg, drivers, Supervisor(armed=True), clock, gain=gain_for(cfg),
                         telemetry_path=None, socket_path=None, state_dir=None, stats=stats)


def test_the_cycle_allocates_nothing_over_100k_cycles(tmp_path: Path) -> None:
    """sys.getallocatedblocks stays flat while the loop runs 10⁵ cycles (slack included)."""
    cfg = make_config(sim={"initial_tilt_deg": 1.0})
    clock = VirtualClock(0)
    drivers = build_all(DriverContext.from_config(cfg, clock))
    service = quiet_service(cfg, drivers, clock, LoopStats(PERIOD_NS, capacity=1024))
    samples: list[int] = []

    class Counting:
        def cycle(self, index: int, deadline_ns: int, wake_ns: int) -> None:
            service.cycle(index, deadline_ns, wake_ns)

        def slack(self, next_deadline_ns: int) -> bool:
            ok = service.slack(next_deadline_ns)
            n = service.stats.cycles
            if n % 10_000 == 0:
                samples.append(sys.getallocatedblocks())
            return ok and n < 100_000

    Loop(PERIOD_NS, clock, clock.sleep_until, service.stats).run(Counting())
    assert service.control.supervisor.state_name == "running"
    # the first samples include warm-up (ring filling, caches); after that, flat
    steady = samples[2:]
    assert max(steady) - min(steady) < 50, samples


@pytest.mark.parametrize("estimator,sensors", [("difference", "ideal"), ("kalman", "realistic")])
def test_the_cycle_creates_no_lasting_containers(tmp_path: Path, estimator: str,
                                                 sensors: str) -> None:
    """With the collector's threshold at 1, every container a cycle kept alive would trigger a
    generation-0 collection: over 5000 cycles there must be next to none (one per cycle would be
    5000). Short-lived tuples freed at once do not count, and need not."""
    import gc

    cfg = make_config(sim={"initial_tilt_deg": 1.0, "sensors": sensors},
                      estimator={"kind": estimator})
    clock = VirtualClock(0)
    service = quiet_service(cfg, build_all(DriverContext.from_config(cfg, clock)), clock,
                            LoopStats(PERIOD_NS))
    for k in range(200):  # warm-up: caches, the ring's first pass
        clock.advance(PERIOD_NS)
        service.cycle(k, clock(), clock())
    collections = []
    old = gc.get_threshold()
    gc.collect()
    gc.set_threshold(1)
    gc.callbacks.append(lambda phase, info: collections.append(phase))
    try:
        for k in range(200, 5200):
            clock.advance(PERIOD_NS)
            service.cycle(k, clock(), clock())
    finally:
        gc.callbacks.pop()
        gc.set_threshold(*old)
    assert service.control.supervisor.state_name == "running"
    assert collections.count("start") <= 20


@pytest.mark.parametrize("armed", [False, True])
def test_a_rig_resting_beyond_max_tilt_waits_instead_of_faulting(tmp_path: Path,
                                                                 armed: bool) -> None:
    """Disarmed, or idle outside the engage window, at 40° on the stop: no fault, zero torque;
    arming is accepted; once lifted into the window it engages."""
    cfg = make_config(safety={"arming": "manual"}, sim={"initial_tilt_deg": 40.0})
    h = Harness(tmp_path, cfg, armed=armed)
    h.cycles(20)
    assert h.supervisor.state_name == ("idle" if armed else "disarmed") and h.torque == 0.0
    if not armed:
        assert h.requests.handle({"cmd": "arm"}) == {"ok": True, "state": "idle"}
        h.cycles(5)
        assert h.supervisor.state_name == "idle"
    truth = h.drivers.inclinometer.truth  # type: ignore[attr-defined]
    truth.theta1, truth.theta1_dot = math.radians(1.0), 0.0
    h.cycles(3)
    assert h.supervisor.state_name == "running"


def test_a_silent_sensor_faults_even_while_disarmed(tmp_path: Path) -> None:
    h = Harness(tmp_path, make_config(safety={"arming": "manual"}), armed=False)
    faulty = Faulty(h.drivers.inclinometer)
    h.service.control.work.inclinometer = faulty  # type: ignore[assignment]
    h.cycles(3)
    assert h.supervisor.state_name == "disarmed"
    faulty.mode = "silent"
    h.cycles(10)
    assert h.supervisor.state_name == "fault"
    assert "inclinometer silent" in (h.supervisor.fault_reason or "")


def test_status_percentiles_cover_only_the_cycles_run(tmp_path: Path) -> None:
    """Ten cycles into a run, the window is those ten, not 4086 unwritten zeros beside them."""
    h = Harness(tmp_path)
    for k in range(1, 11):
        h.stats.record(k * 10_000, k * 100_000)  # 10…100 µs late, 100…1000 µs of work
    status = h.requests.status()
    assert status["wake_latency_us"] == {"p50": 55.0, "p99": 99.1, "max": 100.0}
    assert status["work_us"]["p50"] == 550.0 and status["work_us"]["max"] == 1000.0


def test_a_disk_full_telemetry_says_stopped_with_the_errno_and_counts_lost_rows(
        tmp_path: Path) -> None:
    h = Harness(tmp_path)
    assert h.requests.status()["telemetry"]["error"] is None
    h.cycles(5)
    h.writer.flush()
    h.writer._file.close()
    h.writer._file = open("/dev/full", "w", buffering=1)  # noqa: SIM115 - every write: ENOSPC
    h.cycles(20)
    assert h.running and h.supervisor.state_name == "running"
    t = h.requests.status()["telemetry"]
    assert t["error"] == "ENOSPC" and t["path"].endswith("telemetry.csv")
    assert t["rows"] + t["lost"] == 25 and t["lost"] >= 20
    h.cycles(10)
    assert h.requests.status()["telemetry"]["lost"] == t["lost"] + 10


class Events:
    """A logger that keeps (level, event, fields)."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Any:
        return lambda event, **fields: self.seen.append((level, event, fields))


def test_a_drivers_warning_is_logged_when_it_changes_not_every_slice(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = make_config()
    clock = VirtualClock(0)
    drivers = build_all(DriverContext.from_config(cfg, clock))
    log = Events()
    service = build_service(cfg, drivers, Supervisor(armed=True), clock, gain=gain_for(cfg),
                            telemetry_path=None, socket_path=None, state_dir=None, log=log)
    warning: list[str | None] = [None]
    monkeypatch.setattr(type(drivers.encoder), "warning", property(lambda self: warning[0]))

    def slices(n: int) -> None:
        for k in range(n):
            clock.advance(PERIOD_NS)
            service.cycle(k, clock(), clock())
            assert service.slack(clock() + PERIOD_NS)

    slices(3)
    warning[0] = "CAN bus can0 is error-passive"
    slices(5)
    warning[0] = None
    slices(5)
    changes = [(lvl, ev, f) for lvl, ev, f in log.seen if ev.startswith("driver warning")]
    assert changes == [
        ("warning", "driver warning", {"role": "encoder",
                                       "warning": "CAN bus can0 is error-passive"}),
        ("info", "driver warning cleared", {"role": "encoder",
                                            "previous": "CAN bus can0 is error-passive"})]


class RealRigInclinometer(Inclinometer):
    """An inclinometer with no plant behind it: no truth."""

    @classmethod
    def from_options(cls, options: Any, ctx: DriverContext) -> RealRigInclinometer:
        return cls()

    def _read(self, sample: Sample) -> int:
        return NOTHING


def test_the_wiring_has_true_state_columns_only_when_the_plant_provides_them() -> None:
    cfg = make_config()
    clock = VirtualClock(0)
    sim = build_all(DriverContext.from_config(cfg, clock))
    gain = gain_for(cfg)
    with_truth = wire(cfg, sim, gain, Supervisor(armed=True), ring_rows=8, now_ns=0)
    assert with_truth.ring.columns == BASE_COLUMNS + TRUTH_COLUMNS
    assert with_truth.truth is sim.inclinometer.truth is not None
    rig = Drivers(RealRigInclinometer(), sim.encoder, sim.motor)
    without = wire(cfg, rig, gain, Supervisor(armed=True), ring_rows=8, now_ns=0)
    assert without.ring.columns == BASE_COLUMNS and without.truth is None
    assert without.ring.capacity == 8 and without.step.supervisor is without.supervisor


def test_status_counts_the_constrained_law_s_fallbacks(tmp_path: Path) -> None:
    """``qp_fallbacks`` is null for gpc and, for cgpc, the cycles its QP hit the cap (1 here)."""
    h = Harness(tmp_path)
    h.cycles(3)
    assert h.requests.handle({"cmd": "status"})["qp_fallbacks"] is None
    cfg = make_config(controller={"kind": "cgpc", "horizon": 100,
                                  "constraints": {"max_iterations": 1}},
                      motor={"torque_per_volt": 0.1, "voltage_limit": 10},
                      sim={"initial_tilt_deg": 12.0})
    h = Harness(tmp_path / "cgpc", cfg)
    h.cycles(3)
    assert h.requests.handle({"cmd": "status"})["qp_fallbacks"] >= 1
