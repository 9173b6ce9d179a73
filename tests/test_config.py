"""gpcd.config: the paper's defaults (Table 1, N = 40, λ = 40, Q = I₃, T = 10 ms), the packaged
``config/sim.yaml`` (``gpcd.configs``), and every refusal of issue 2 item 2 through the CLI:
exit 2, one line on stderr naming the file, the dotted key (or the YAML line) and the reason."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import yaml

from gpcd.config import Config, from_mapping, load, parse
from gpcd.configreader import ConfigError

Cli = Callable[[list[Any]], Any]
"""The ``cli`` fixture of conftest.py: runs gpcd in-process, returns (status, out, err)."""


def test_defaults_are_the_papers() -> None:
    """Table 1's parameters and Table 2's control parameters with N1 = 1 (DESIGN.md), T = 10 ms."""
    c = Config()
    p = c.plant
    assert (p.m1, p.m2, p.l1, p.l2, p.i1, p.i2) == (3.30810, 3.33081, 0.06, 0.044, 0.0314683,
                                                    0.0004176)
    assert p.g == 9.81
    k = c.controller
    assert (k.kind, k.period_s, k.horizon, k.lambda_, k.terminal_weight) == \
        ("gpc", 0.01, 40, 40.0, (1.0, 1.0, 1.0))
    assert c.estimator.kind == "difference"
    assert (c.sim.initial_tilt_deg, c.sim.inertia_error, c.sim.sensors) == (18.0, 0.0, "ideal")
    assert c.motor.torque_limit_nm == pytest.approx(c.motor.torque_per_volt
                                                    * c.motor.voltage_limit)
    assert all(c.drivers.spec(r).kind == "sim" for r in ("inclinometer", "encoder", "motor"))
    assert c.safety.arming == "auto"


def test_empty_document_is_the_defaults() -> None:
    assert dataclasses.replace(parse("", "<empty>"), source="<defaults>") == Config()
    assert dataclasses.replace(parse("{}\n", "<empty>"), source="<defaults>") == Config()


def test_packaged_sim_yaml_equals_the_defaults() -> None:
    """``load()`` with no path reads ``gpcd.configs/sim.yaml``: every value equals the default,
    and the packaged file is the one in ``config/``."""
    packaged = resources.files("gpcd.configs").joinpath("sim.yaml").read_text("utf-8")
    source = Path(__file__).resolve().parents[1] / "config" / "sim.yaml"
    assert packaged == source.read_text("utf-8")
    assert yaml.safe_load(packaged)["controller"]["horizon"] == 40
    config = load()
    assert "sim.yaml" in config.source
    assert dataclasses.replace(config, source="<defaults>") == Config()


def test_values_are_read_into_the_dataclasses(write_config: Callable[..., Path]) -> None:
    path = write_config("plant: {m1: 2}\ncontroller: {period_s: 0.005, horizon: 80, lambda: 7,"
                        " terminal_weight: [1, 2, 3, 4]}\nsim: {inertia_error: 0.45}\n")
    c = load(path)
    assert c.source == str(path)
    assert c.plant.m1 == 2.0 and isinstance(c.plant.m1, float)
    assert (c.controller.period_s, c.controller.horizon, c.controller.lambda_) == (0.005, 80, 7.0)
    assert c.controller.terminal_weight == (1.0, 2.0, 3.0, 4.0)
    assert c.sim.inertia_error == 0.45
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.controller.horizon = 3  # type: ignore[misc]


REFUSED = [
    # (YAML, the dotted key, words of the reason)
    ("controler: {horizon: 40}\n", "controler", "unknown key"),
    ("controller: {horizn: 40}\n", "controller.horizn", "unknown key"),
    ("plant: {m3: 1}\n", "plant.m3", "unknown key"),
    ("runtime: {telemetry: {pth: /tmp/x}}\n", "runtime.telemetry.pth", "unknown key"),
    ("runtime: {realtime: {prio: 3}}\n", "runtime.realtime.prio", "unknown key"),
    ("drivers: {allow_mixd: true}\n", "drivers.allow_mixd", "unknown key"),
    ("estimator: {kind: magic}\n", "estimator.kind", "must be one of"),
    ("plant: {m1: heavy}\n", "plant.m1", "number"),
    ("plant: {m1: true}\n", "plant.m1", "number"),
    ("plant: {m1: .inf}\n", "plant.m1", "finite"),
    ("plant: {m1: [1]}\n", "plant.m1", "number"),
    ("plant: 3\n", "plant", "mapping"),
    ("- plant\n", "(top level)", "mapping"),
    ("controller: {period_s: 10ms}\n", "controller.period_s", "number"),
    ("safety: {arming: 1}\n", "safety.arming", "string"),
    ("sim: {initial_tilt_deg: null}\n", "sim.initial_tilt_deg", "number"),
    *[(f"plant: {{{name}: {value}}}\n", f"plant.{name}", "> 0")
      for name in ("m1", "m2", "l1", "l2", "i1", "i2", "g") for value in ("0", "-1.5")],
    ("controller: {period_s: 0}\n", "controller.period_s", "> 0"),
    ("controller: {period_s: -0.01}\n", "controller.period_s", "> 0"),
    ("controller: {horizon: 2.5}\n", "controller.horizon", "integer"),
    ("controller: {horizon: 0}\n", "controller.horizon", ">= 1"),
    ("controller: {horizon: -4}\n", "controller.horizon", ">= 1"),
    ("controller: {horizon: true}\n", "controller.horizon", "integer"),
    ("controller: {horizon: '40'}\n", "controller.horizon", "integer"),
    ("controller: {lambda: 0}\n", "controller.lambda", "> 0"),
    ("controller: {lambda: -40}\n", "controller.lambda", "> 0"),
    ("controller: {terminal_weight: [1, 1]}\n", "controller.terminal_weight", "3 or 4"),
    ("controller: {terminal_weight: [1, 1, 1, 1, 1]}\n", "controller.terminal_weight", "3 or 4"),
    ("controller: {terminal_weight: [1, -1, 1]}\n", "controller.terminal_weight", ">= 0"),
    ("controller: {terminal_weight: [1, 1, x]}\n", "controller.terminal_weight", "numbers"),
    ("controller: {terminal_weight: [1, .nan, 1]}\n", "controller.terminal_weight", "numbers"),
    ("controller: {terminal_weight: 1}\n", "controller.terminal_weight", "3 or 4"),
    ("drivers: {motor: {kind: stepper}}\n", "drivers.motor.kind", "must be one of"),
    ("drivers: {inclinometer: {kind: laser}}\n", "drivers.inclinometer.kind", "must be one of"),
    ("controller: {horizon: 4}\n", "controller.horizon", "not stabilising"),
    ("controller: {period_s: 2}\n", "controller.period_s", "<= 1"),
    ("motor: {torque_per_volt: 0}\n", "motor.torque_per_volt", "> 0"),
    ("motor: {voltage_limit: -10}\n", "motor.voltage_limit", "> 0"),
    ("motor: {sign: 2}\n", "motor.sign", "1 or -1"),
    ("safety: {engage_tilt_deg: 40}\n", "safety.engage_tilt_deg", "below safety.max_tilt_deg"),
    ("safety: {max_tilt_deg: 95}\n", "safety.max_tilt_deg", "<= 90"),
    ("safety: {max_wheel_speed_rad_s: 0}\n", "safety.max_wheel_speed_rad_s", "> 0"),
    ("safety: {sensor_timeout_s: 0}\n", "safety.sensor_timeout_s", "> 0"),
    ("safety: {max_overruns: 0}\n", "safety.max_overruns", ">= 1"),
    ("safety: {arming: later}\n", "safety.arming", "must be one of"),
    ("sim: {inertia_error: -1}\n", "sim.inertia_error", "> -1"),
    ("sim: {initial_tilt_deg: 100}\n", "sim.initial_tilt_deg", "<= 90"),
    ("sim: {sensors: perfect}\n", "sim.sensors", "must be one of"),
    ("sim: {max_step_s: 0}\n", "sim.max_step_s", "> 0"),
    ("runtime: {telemetry: {max_bytes: 100}}\n", "runtime.telemetry.max_bytes", ">= 4096"),
    ("runtime: {telemetry: {keep: -1}}\n", "runtime.telemetry.keep", ">= 0"),
    ("runtime: {realtime: {priority: 100}}\n", "runtime.realtime.priority", "<= 99"),
    ("runtime: {realtime: {cpu: -1}}\n", "runtime.realtime.cpu", ">= 0"),
    ("drivers: {motor: sim}\n", "drivers.motor", "mapping"),
]


@pytest.mark.parametrize(("text", "key", "words"), REFUSED,
                         ids=[f"{key}:{text.strip()}" for text, key, _ in REFUSED])
def test_refused_via_the_cli(text: str, key: str, words: str, cli: Cli,
                             write_config: Callable[..., Path]) -> None:
    """Exit 2, nothing on stdout, exactly one line on stderr: file, dotted key, reason."""
    path = write_config(text)
    r = cli(["gain", "--config", path])
    assert r.status == 2
    assert r.out == ""
    assert r.err.count("\n") == 1 and r.err.endswith("\n")
    assert f"{path}: {key}: " in r.err
    assert words in r.err
    assert "Traceback" not in r.err


def test_the_error_carries_file_key_and_reason() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping({"controller": {"lambda": 0}}, "cfg.yaml")
    assert (info.value.source, info.value.key) == ("cfg.yaml", "controller.lambda")
    assert "> 0" in info.value.reason
    assert str(info.value).startswith("cfg.yaml: controller.lambda: ")


@pytest.mark.parametrize(("text", "line"), [
    ("controller:\n  horizon: [1, 2\n", "line 3"),
    ("controller:\n  horizon: 3\n lambda: 2\n", "line 3"),
    ("plant: {m1: 1\n", "line 2"),
    ("controller:\n  horizon: 40\nplant: {}\ncontroller:\n  horizon: 4\n", "line 4"),
])
def test_yaml_syntax_error_names_the_line(text: str, line: str, cli: Cli,
                                          write_config: Callable[..., Path]) -> None:
    path = write_config(text)
    r = cli(["gain", "--config", path])
    assert r.status == 2
    assert r.err.count("\n") == 1
    assert f"{path}: {line}: YAML syntax error" in r.err


def test_missing_file(cli: Cli, tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    r = cli(["simulate", "--config", missing])
    assert r.status == 2
    assert r.err == f"gpcd simulate: error: {missing}: no such file\n"


def test_a_directory_is_not_a_config(cli: Cli, tmp_path: Path) -> None:
    r = cli(["gain", "--config", tmp_path])
    assert r.status == 2 and r.err.count("\n") == 1 and str(tmp_path) in r.err


@pytest.mark.parametrize("args", [
    ["frobnicate"],
    [],
    ["gain", "--bogus"],
    ["simulate", "--duration", "-1"],
    ["simulate", "--duration", "0"],
    ["simulate", "--duration", "abc"],
    ["simulate", "--duration", "inf"],
    ["plot"],
])
def test_bad_arguments(args: list[str], cli: Cli) -> None:
    """argparse errors are one line, exit 2, no usage block."""
    r = cli(args)
    assert r.status == 2
    assert r.out == ""
    assert r.err.count("\n") == 1 and r.err.startswith("gpcd")


@pytest.mark.parametrize(("text", "words"), [
    ("controler: {horizon: 40}\n", ": controler: unknown key"),
    ("controller: {horizon: 2.5}\n", ": controller.horizon: must be an integer"),
])
def test_refusal_as_a_process(text: str, words: str, write_config: Callable[..., Path]) -> None:
    """The installed entry point (``python -m gpcd``) behaves the same: exit 2, one line."""
    path = write_config(text)
    proc = subprocess.run([sys.executable, "-m", "gpcd", "gain", "--config", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and str(path) + words in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.fixture
def real_kind(monkeypatch: pytest.MonkeyPatch) -> str:
    """A stand-in real driver kind for every role, registered for one test."""
    from drivers import registry

    for role in ("inclinometer", "encoder", "motor"):
        monkeypatch.setitem(registry.BUILTIN[role], "rigtest", "no_such_module:Driver")
    return "rigtest"


def test_mixing_sim_and_real_drivers_is_refused(real_kind: str, cli: Cli,
                                                write_config: Callable[..., Path]) -> None:
    path = write_config(f"drivers:\n  encoder: {{kind: {real_kind}}}\n")
    r = cli(["gain", "--config", path])
    assert r.status == 2 and r.err.count("\n") == 1
    assert f"{path}: drivers.encoder.kind: mixes sim and real" in r.err
    allowed = load(write_config(f"drivers:\n  encoder: {{kind: {real_kind}}}\n"
                                "  allow_mixed: true\n", "mixed.yaml"))
    assert allowed.drivers.encoder.kind == real_kind and allowed.drivers.allow_mixed


def test_arming_defaults_to_manual_unless_all_drivers_are_sim(real_kind: str) -> None:
    """DESIGN.md: auto arming is the default for sim drivers only (a dry-run motor counts)."""
    rig = parse("drivers:\n" + "".join(f"  {r}: {{kind: {real_kind}}}\n"
                                       for r in ("inclinometer", "encoder", "motor")), "<rig>")
    assert rig.safety.arming == "manual"
    assert parse("drivers: {motor: {kind: none}}\n", "<dry>").safety.arming == "auto"
    assert parse("safety: {arming: manual}\n", "<sim>").safety.arming == "manual"


def test_exponent_notation_is_a_number(cli: Cli, write_config: Callable[..., Path]) -> None:
    """``period_s: 1e-3`` (SI units invite it) is 1 ms, not the string '1e-3'."""
    import json

    path = write_config("controller: {period_s: 1e-3, horizon: 4e2}\n")
    r = cli(["gain", "--config", path])
    assert r.status == 2 and "controller.horizon: must be an integer, not 400.0" in r.err
    path = write_config("controller: {period_s: 1e-3, horizon: 400}\n")
    g = json.loads(cli(["gain", "--config", path, "--json"]).out)
    assert (g["period_s"], g["horizon"]) == (0.001, 400)


def test_runtime_safety_and_motor_values_are_read(write_config: Callable[..., Path]) -> None:
    c = load(write_config(
        "runtime:\n  realtime: {enabled: false, priority: 50, cpu: 1, lock_memory: false}\n"
        "  runtime_dir: /run/x\n  telemetry: {path: /var/log/t.csv, max_bytes: 8192, keep: 2}\n"
        "safety: {arming: manual, engage_tilt_deg: 5, max_tilt_deg: 10, max_overruns: 3}\n"
        "motor: {torque_per_volt: 0.5, voltage_limit: 4, sign: -1}\n"))
    rt = c.runtime
    assert (rt.realtime.enabled, rt.realtime.priority, rt.realtime.cpu,
            rt.realtime.lock_memory) == (False, 50, 1, False)
    assert rt.runtime_dir == "/run/x"
    assert (rt.telemetry.path, rt.telemetry.max_bytes, rt.telemetry.keep) == \
        ("/var/log/t.csv", 8192, 2)
    assert (c.safety.arming, c.safety.engage_tilt_deg, c.safety.max_tilt_deg,
            c.safety.max_overruns) == ("manual", 5.0, 10.0, 3)
    assert (c.motor.sign, c.motor.torque_limit_nm) == (-1, 2.0)
