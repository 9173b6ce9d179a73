"""gpcd.safety: each pure check with its threshold, and the arming state machine
(DESIGN.md §Safety: disarmed → arm → idle → engage → running; a latched fault; reset → disarmed)."""

from __future__ import annotations

import math

import pytest

from gpcd.config import SafetyConfig
from gpcd.safety import (
    DISARMED,
    FAULT,
    IDLE,
    RUNNING,
    STATE_NAMES,
    STOPPING,
    Limits,
    Supervisor,
    check,
)

LIMITS = Limits(engage_tilt_rad=math.radians(20.0), max_tilt_rad=math.radians(35.0),
                max_wheel_speed_rad_s=1500.0, sensor_timeout_ns=50_000_000, max_overruns=10)


def test_limits_from_config_convert_units() -> None:
    """Degrees → radians and seconds → integer nanoseconds."""
    limits = Limits.from_config(SafetyConfig(engage_tilt_deg=10.0, max_tilt_deg=30.0,
                                             max_wheel_speed_rad_s=900.0, sensor_timeout_s=0.02,
                                             max_overruns=4))
    assert limits.engage_tilt_rad == pytest.approx(math.pi / 18)
    assert limits.max_tilt_rad == pytest.approx(math.pi / 6)
    assert limits.max_wheel_speed_rad_s == 900.0
    assert limits.sensor_timeout_ns == 20_000_000
    assert isinstance(limits.sensor_timeout_ns, int)
    assert limits.max_overruns == 4


def test_a_safe_state_passes() -> None:
    assert check(LIMITS, math.radians(34.9), -50.0, -1499.0, 50_000_000, 0) is None


@pytest.mark.parametrize(("state", "words"), [
    ((math.nan, 0.0, 0.0), "non-finite"),
    ((0.0, math.inf, 0.0), "non-finite"),
    ((0.0, 0.0, -math.inf), "non-finite"),
    ((0.0, 0.0, math.nan), "non-finite"),
    ((math.radians(35.1), 0.0, 0.0), "max_tilt_deg"),
    ((math.radians(-35.1), 0.0, 0.0), "max_tilt_deg"),
    ((0.0, 0.0, 1500.5), "max_wheel_speed_rad_s"),
    ((0.0, 0.0, -1500.5), "max_wheel_speed_rad_s"),
])
def test_each_state_check(state: tuple[float, float, float], words: str) -> None:
    """Non-finite numbers, tilt beyond max_tilt (either side), wheel over speed (either way)."""
    reason = check(LIMITS, *state, 0, 0)
    assert reason is not None and words in reason


def test_tilt_reason_names_the_angle_in_degrees() -> None:
    reason = check(LIMITS, math.radians(-40.0), 0.0, 0.0, 0, 0)
    assert reason is not None and "-40.0 deg" in reason


@pytest.mark.parametrize(("body_age", "wheel_age", "words"), [
    (50_000_001, 0, "inclinometer silent"),
    (0, 50_000_001, "encoder silent"),
])
def test_sensor_timeouts(body_age: int, wheel_age: int, words: str) -> None:
    """A sensor silent for longer than sensor_timeout (not equal) is a fault, named by role."""
    reason = check(LIMITS, 0.0, 0.0, 0.0, body_age, wheel_age)
    assert reason is not None and words in reason
    assert check(LIMITS, 0.0, 0.0, 0.0, 50_000_000, 50_000_000) is None


def test_state_names() -> None:
    assert [STATE_NAMES[s] for s in (DISARMED, IDLE, RUNNING, FAULT, STOPPING)] == \
        ["disarmed", "idle", "running", "fault", "stopping"]


def test_manual_arming_sequence() -> None:
    """disarmed → arm → idle; engaged only inside the window → running."""
    sup = Supervisor(armed=False)
    assert sup.state == DISARMED and sup.state_name == "disarmed"
    sup.engage_if(0.0, LIMITS)
    assert sup.state == DISARMED  # never engages unarmed
    assert sup.arm() is True
    assert sup.state == IDLE
    assert sup.arm() is False and sup.state == IDLE
    sup.engage_if(math.radians(20.0), LIMITS)  # the window is open: < engage_tilt
    assert sup.state == IDLE
    sup.engage_if(math.radians(-19.9), LIMITS)
    assert sup.state == RUNNING
    assert sup.arm() is False and sup.state == RUNNING


def test_auto_arming_starts_idle() -> None:
    assert Supervisor(armed=True).state == IDLE


@pytest.mark.parametrize("armed", [False, True])
def test_fault_latches_with_its_first_reason(armed: bool) -> None:
    """A fault holds through arm and engage; a second reason does not replace the first."""
    sup = Supervisor(armed=armed)
    sup.latch("first")
    sup.latch("second")
    assert (sup.state, sup.fault_reason, sup.state_name) == (FAULT, "first", "fault")
    assert sup.arm() is False
    sup.engage_if(0.0, LIMITS)
    sup.stop()
    assert (sup.state, sup.fault_reason) == (FAULT, "first")


def test_reset_returns_to_disarmed() -> None:
    """reset: fault → disarmed with no reason; arming again is a separate step."""
    sup = Supervisor(armed=True)
    sup.engage_if(0.0, LIMITS)
    assert sup.reset() is False and sup.state == RUNNING
    sup.latch("tilt")
    assert sup.reset() is True
    assert (sup.state, sup.fault_reason) == (DISARMED, None)
    sup.engage_if(0.0, LIMITS)
    assert sup.state == DISARMED
    assert sup.arm() is True and sup.state == IDLE


def test_a_persisted_fault_survives_a_restart() -> None:
    """A supervisor built with a stored fault starts in it, even with auto arming."""
    sup = Supervisor(armed=True, fault_reason="tilt 40 deg")
    assert (sup.state, sup.fault_reason) == (FAULT, "tilt 40 deg")
    sup.engage_if(0.0, LIMITS)
    assert sup.state == FAULT


def test_stop_enters_stopping() -> None:
    sup = Supervisor(armed=True)
    sup.engage_if(0.0, LIMITS)
    sup.stop()
    assert sup.state == STOPPING
    sup.engage_if(0.0, LIMITS)
    assert sup.state == STOPPING


def test_the_tilt_limit_applies_only_while_running() -> None:
    """A body resting beyond max_tilt with the controller idle or disarmed is no fault; the
    sensor checks still are, in every state."""
    assert check(LIMITS, math.radians(40.0), 0.0, 0.0, 0, 0, running=False) is None
    assert "max_tilt_deg" in (check(LIMITS, math.radians(40.0), 0.0, 0.0, 0, 0, running=True)
                              or "")
    assert "non-finite" in (check(LIMITS, math.nan, 0.0, 0.0, 0, 0, running=False) or "")
    assert "wheel speed" in (check(LIMITS, 0.0, 0.0, 1600.0, 0, 0, running=False) or "")
    assert "silent" in (check(LIMITS, math.radians(40.0), 0.0, 0.0, 60_000_000, 0,
                              running=False) or "")
