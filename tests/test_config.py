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
    *[(f"plant: {{{name}: {value}}}\n", f"plant.{name}", "must be >= ")
      for name in ("m1", "m2", "l1", "l2", "i1", "i2", "g") for value in ("0", "-1.5")],
    ("controller: {period_s: 0}\n", "controller.period_s", ">= 1e-05"),
    ("controller: {period_s: -0.01}\n", "controller.period_s", ">= 1e-05"),
    ("controller: {horizon: 2.5}\n", "controller.horizon", "integer"),
    ("controller: {horizon: 0}\n", "controller.horizon", ">= 1"),
    ("controller: {horizon: -4}\n", "controller.horizon", ">= 1"),
    ("controller: {horizon: true}\n", "controller.horizon", "integer"),
    ("controller: {horizon: '40'}\n", "controller.horizon", "integer"),
    ("controller: {lambda: 0}\n", "controller.lambda", ">= 1e-06"),
    ("controller: {lambda: -40}\n", "controller.lambda", ">= 1e-06"),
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
    ("sim: {inertia_error: -1}\n", "sim.inertia_error", ">= -0.99"),
    ("sim: {initial_tilt_deg: 100}\n", "sim.initial_tilt_deg", "<= 90"),
    ("sim: {sensors: perfect}\n", "sim.sensors", "must be one of"),
    ("sim: {max_step_s: 0}\n", "sim.max_step_s", ">= 1e-05"),
    ("runtime: {telemetry: {max_bytes: 100}}\n", "runtime.telemetry.max_bytes", ">= 65536"),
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
    assert ">= 1e-06" in info.value.reason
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
        "  runtime_dir: /run/x\n  telemetry: {path: /var/log/t.csv, max_bytes: 65536, keep: 2}\n"
        "safety: {arming: manual, engage_tilt_deg: 5, max_tilt_deg: 10, max_overruns: 3}\n"
        "motor: {torque_per_volt: 0.5, voltage_limit: 4, sign: -1}\n"))
    rt = c.runtime
    assert (rt.realtime.enabled, rt.realtime.priority, rt.realtime.cpu,
            rt.realtime.lock_memory) == (False, 50, 1, False)
    assert rt.runtime_dir == "/run/x"
    assert (rt.telemetry.path, rt.telemetry.max_bytes, rt.telemetry.keep) == \
        ("/var/log/t.csv", 65536, 2)
    assert (c.safety.arming, c.safety.engage_tilt_deg, c.safety.max_tilt_deg,
            c.safety.max_overruns) == ("manual", 5.0, 10.0, 3)
    assert (c.motor.sign, c.motor.torque_limit_nm) == (-1, 2.0)


# --- issue 8 items 24-26: bombs, deep nesting, huge integers, every numeric key bounded ----------

def billion_laughs() -> str:
    """The classic 9 × 9 levels of aliases: ~340 bytes, 9⁹ strings once expanded."""
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def one_line(r: Any, status: int = 2) -> str:
    assert r.status == status, r.err
    assert r.out == "" and r.err.count("\n") == 1 and "Traceback" not in r.err, r.err
    return str(r.err)


@pytest.mark.parametrize(("text", "words"), [
    (billion_laughs(), "line 5: refused: more than 10000 values"),
    ("plant: {m1: [" + ",".join(["1"] * 300_000) + "]}\n", "line 1: refused: more than 10000"),
    ("a: &a [1, *a]\n", "line 1: refused: an alias inside its own anchor"),
    ("plant: " + "[" * 600 + "]" * 600 + "\n", "line 1: refused: nested deeper than 32 levels"),
    ("plant: " + "{a: " * 499 + "1" + "}" * 499 + "\n", "refused: nested deeper than 32"),
    ("plant: {m1: " + "9" * 5000 + "}\n", "line 1: refused: an integer of more than 30 digits"),
    ("sim: {seed: 0b" + "1" * 20000 + "}\n", "line 1: refused: an integer of more than 30"),
])
def test_bombs_are_refused_quickly_by_their_line(text: str, words: str, cli: Cli,
                                                write_config: Callable[..., Path]) -> None:
    """A 338-byte alias bomb took 47 s and 2.2 GB, then a MemoryError traceback; nesting and
    huge integers were tracebacks. Each is one line now, within a second."""
    import time

    path = write_config(text)
    start = time.perf_counter()
    err = one_line(cli(["gain", "--config", path]))
    assert time.perf_counter() - start < 3.0
    assert f"{path}: " in err and words in err


def test_a_huge_file_is_refused_unread(cli: Cli, tmp_path: Path) -> None:
    """A 6 MB list (73 s before): refused by its size, before YAML reads a byte of it."""
    path = tmp_path / "big.yaml"
    path.write_text("plant: {m1: [" + ",".join(["1"] * 3_000_000) + "]}\n", encoding="utf-8")
    err = one_line(cli(["gain", "--config", path]))
    assert f"{path}: refused: larger than 1048576 bytes" in err


def test_anchors_and_merge_keys_within_the_bound_still_work(write_config: Callable[..., Path]
                                                           ) -> None:
    c = load(write_config("controller: &c {horizon: 50}\nsim:\n  disturbances:\n"
                          "    - &push {kind: impulse, start_s: 1, torque_nm: 0.2}\n"
                          "    - {<<: *push, start_s: 2}\n"))
    assert c.controller.horizon == 50
    assert [d.start_s for d in c.sim.disturbances] == [1.0, 2.0]


@pytest.mark.parametrize(("text", "key", "words"), [
    # the cases of the issue: a traceback (exit 1) each before
    ("plant: {g: 1.0e308}\n", "plant.g", "<= 100"),
    ("controller: {terminal_weight: [1.0e308, 1, 1]}\n", "controller.terminal_weight", "<= 1e+09"),
    ("estimator: {kind: kalman, process_noise_nm: 1.0e300}\n", "estimator.process_noise_nm",
     "<= 100"),
    ("sim: {disturbances: [{kind: impulse, start_s: 1.0e300}]}\n", "sim.disturbances[0].start_s",
     "<= 86400"),
    ("runtime: {telemetry: {keep: 1000000000}}\n", "runtime.telemetry.keep", "<= 100"),
    ("runtime: {telemetry: {keep: 100000, max_bytes: 4096}}\n", "runtime.telemetry.max_bytes",
     ">= 65536"),
    ("runtime: {telemetry: {keep: 100000, max_bytes: 65536}}\n", "runtime.telemetry.keep",
     "<= 100"),
    ("runtime: {telemetry: {keep: 10, max_bytes: 4096}}\n", "runtime.telemetry.max_bytes",
     ">= 65536"),
    ("sim: {max_step_s: 1.0e-9}\n", "sim.max_step_s", ">= 1e-05"),
    # the body diverging by more than e^5 over one period: the model's exponential overflows
    ("plant: {l1: 0.0001, l2: 0.0001, i1: 1.0e-8, g: 100}\ncontroller: {period_s: 1}\n",
     "controller.period_s", "pole x period must be <= 5"),
    # within every bound, but a combination the Kalman design cannot solve: named, exit 2
    ("plant: {i2: 1.0e-4, m2: 0.001, l2: 0.01, m1: 0.1, l1: 0.01, i1: 0.01}\n"
     "controller: {period_s: 0.01}\nestimator: {kind: kalman, process_noise_nm: 100, "
     "inclinometer_noise_deg: 1, encoder_noise_rad: 1.0e-7}\n",
     "estimator", "the numerics fail on these values"),
])
def test_values_are_refused_by_key_not_a_traceback(text: str, key: str, words: str, cli: Cli,
                                                   write_config: Callable[..., Path]) -> None:
    path = write_config(text)
    commands = [["simulate", "--duration", "0.1"]]
    if key != "estimator":  # the gain does not build the estimator
        commands.append(["gain"])
    for args in commands:
        err = one_line(cli([*args, "--config", path]))
        assert f"{path}: {key}: " in err and words in err
        assert "Error" not in err.split(words)[0]  # no Python class name before the reason


BOUNDS: list[tuple[str, float, float] | tuple[str, float, float, dict[str, Any]]] = [
    # dotted key, lowest and highest value accepted (README's config table)[, other keys set]
    ("plant.m1", 1e-3, 1e3), ("plant.m2", 1e-3, 1e3), ("plant.l1", 1e-4, 10),
    ("plant.l2", 1e-4, 10), ("plant.i1", 1e-8, 1e3), ("plant.i2", 1e-8, 1e3),
    ("plant.g", 0.1, 100),
    ("controller.period_s", 1e-5, 1, {"plant": {"g": 0.1}}),  # pole x period <= 5 too
    ("controller.horizon", 1, 100_000),
    ("controller.lambda", 1e-6, 1e9), ("estimator.cutoff_hz", 1e-9, 1e5),
    ("estimator.process_noise_nm", 1e-4, 100), ("estimator.inclinometer_noise_deg", 1e-4, 10),
    ("estimator.encoder_noise_rad", 1e-7, 1), ("motor.torque_per_volt", 1e-9, 1e3),
    ("motor.voltage_limit", 1e-9, 1e3),
    ("safety.max_tilt_deg", 1e-9, 90, {"safety": {"engage_tilt_deg": 1e-10}}),
    ("safety.engage_tilt_deg", 1e-9, 34), ("safety.max_wheel_speed_rad_s", 1e-9, 1e5),
    ("safety.sensor_timeout_s", 1e-9, 10), ("safety.max_overruns", 1, 1_000_000),
    ("sim.initial_tilt_deg", -90, 90), ("sim.inertia_error", -0.99, 100),
    ("sim.seed", 0, 2**64 - 1), ("sim.max_step_s", 1e-5, 0.1), ("sim.duration_s", 1e-9, 86_400),
    ("sim.sensor_model.inclinometer.rate_hz", 1, 1e5),
    ("sim.sensor_model.inclinometer.noise_deg", 0, 10),
    ("sim.sensor_model.inclinometer.resolution_deg", 0, 10),
    ("sim.sensor_model.inclinometer.bandwidth_hz", 0.01, 1e5),
    ("sim.sensor_model.inclinometer.latency_s", 0, 1),
    ("sim.sensor_model.inclinometer.bias_deg", -45, 45),
    ("sim.sensor_model.encoder.counts_per_rev", 1, 2**31),
    ("sim.sensor_model.encoder.rate_hz", 1, 1e5),
    ("sim.sensor_model.drive.current_limit_a", 1e-9, 1e4),
    ("sim.sensor_model.drive.torque_constant_nm_per_a", 1e-9, 100),
    ("sim.sensor_model.drive.supply_v", 1e-9, 1e4),
    ("sim.sensor_model.drive.resistance_ohm", 1e-6, 1e4),
    ("runtime.realtime.priority", 1, 99), ("runtime.realtime.cpu", 0, 1023),
    ("runtime.telemetry.max_bytes", 65_536, 2**50), ("runtime.telemetry.keep", 0, 100),
]
"""Keys whose bounds above include 1e-9 are strict (> 0): the value just above is accepted."""
DISTURBANCE_BOUNDS = [("impulse", "start_s", 0, 86_400), ("impulse", "duration_s", 1e-9, 86_400),
                      ("impulse", "torque_nm", -1e4, 1e4), ("constant", "torque_nm", -1e4, 1e4),
                      ("mass", "mass_kg", 1e-9, 1e4), ("mass", "distance_m", 0, 100),
                      ("mass", "angle_deg", -180, 180)]
"""Entries of ``sim.disturbances`` (a ``mass`` entry also has ``mass_kg: 1``)."""


def nested(key: str, value: Any) -> dict[str, Any]:
    for part in reversed(key.split(".")):
        value = {part: value}
    return value  # type: ignore[no-any-return]


def merged(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def beyond(value: float, side: int) -> float:
    """Just outside a bound: below the lowest (side −1), above the highest (+1)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 1:
        return value + side
    if value == 1e-9:
        return 0.0  # a strict bound: 0 is refused
    return value * 2.0 ** side if value > 0 else value + side * max(1.0, abs(value) * 0.01)


def bound_cases() -> list[tuple[str, dict[str, Any], str]]:
    cases = []
    for key, low, high, *context in BOUNDS:
        for side, edge in ((-1, low), (1, high)):
            for value, refused in ((edge, ""), (beyond(edge, side), key)):
                data = merged(context[0] if context else {}, nested(key, value))
                cases.append((f"{key}={value}", data, refused))
    for kind, name, low, high in DISTURBANCE_BOUNDS:
        for side, edge in ((-1, low), (1, high)):
            for value, key in ((edge, ""), (beyond(edge, side), f"sim.disturbances[0].{name}")):
                entry = {"kind": kind, **({"mass_kg": 1} if kind == "mass" else {}), name: value}
                cases.append((f"{kind}.{name}={value}", {"sim": {"disturbances": [entry]}}, key))
    return cases


@pytest.mark.parametrize(("data", "key"), [c[1:] for c in bound_cases()],
                         ids=[c[0] for c in bound_cases()])
def test_every_numeric_key_is_bounded(data: dict[str, Any], key: str, cli: Cli,
                                      write_config: Callable[..., Path]) -> None:
    """At each bound the config is accepted (and ``gain``, a short ``simulate`` end without a
    traceback: a refused gain or a fall are results); just beyond it, refused by its key."""
    import json

    path = write_config(json.dumps(data) + "\n")
    if key:
        err = one_line(cli(["gain", "--config", path]))
        assert f"{path}: {key}: must be" in err
        return
    config = load(path)  # accepted as written
    assert config.source == str(path)
    for args in (["gain"], ["simulate", "--duration", "0.05", "--json"]):
        r = cli([*args, "--config", path])
        assert r.status in (0, 2) and "Traceback" not in r.err
        if r.status == 2:  # only the gain's own verdicts, by key
            assert r.err.count("\n") == 1 and ": controller" in r.err, r.err


# --- issue 8 item 19: a relative telemetry path is the config file's folder's ------------------

def test_a_relative_telemetry_path_is_taken_from_the_config_files_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "etc"
    folder.mkdir()
    (folder / "rel.yaml").write_text("runtime: {telemetry: {path: logs/t.csv}}\n", "utf-8")
    (folder / "abs.yaml").write_text("runtime: {telemetry: {path: /var/log/t.csv}}\n", "utf-8")
    monkeypatch.chdir(tmp_path)  # elsewhere, and the config named relatively
    assert load("etc/rel.yaml").runtime.telemetry.path == str(folder / "logs" / "t.csv")
    assert load(folder / "abs.yaml").runtime.telemetry.path == "/var/log/t.csv"
    # text that is no file (the packaged default is one) keeps it: the daemon's working folder
    assert parse("runtime: {telemetry: {path: t.csv}}\n", "<text>").runtime.telemetry.path == \
        "t.csv"
    with pytest.raises(ConfigError, match="runtime.telemetry.path: must name a file"):
        parse("runtime: {telemetry: {path: ''}}\n", "<text>")


def test_the_daemon_writes_a_relative_telemetry_path_beside_its_config(tmp_path: Path) -> None:
    """``gpcd start`` run from another folder: the CSV lands beside the config file."""
    folder, elsewhere = tmp_path / "rig", tmp_path / "elsewhere"
    folder.mkdir()
    elsewhere.mkdir()
    config = folder / "gpcd.yaml"
    config.write_text(f"runtime:\n  runtime_dir: {tmp_path / 'run'}\n  state_dir: "
                      f"{tmp_path / 'state'}\n  realtime: {{enabled: false}}\n"
                      "  telemetry: {path: run.csv}\n", "utf-8")
    proc = subprocess.run([sys.executable, "-m", "gpcd", "start", "--duration", "0.2",
                           "--config", "../rig/gpcd.yaml"], cwd=elsewhere, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert (folder / "run.csv").read_text("ascii").startswith("cycle,t,")
    assert not (elsewhere / "run.csv").exists()


# --- issue 9 item 5: the config and the driver registry apart -----------------------------------

def test_the_config_imports_no_driver() -> None:
    """``gpcd.config`` reads the drivers section without asking the registry (no cycle
    drivers.base ⇢ gpcd.config ⇢ drivers.registry): importing it and loading a config imports
    no module of ``drivers``."""
    code = ("import sys\nfrom gpcd.config import load\nload()\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'drivers'))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert (proc.returncode, proc.stdout) == (0, "[]\n"), proc.stderr


RIG_OF_LASERS = "drivers:\n" + "".join(f"  {role}: {{kind: laser, port: /dev/x}}\n"
                                       for role in ("inclinometer", "encoder", "motor"))


def test_driver_kinds_are_checked_against_what_the_caller_passes() -> None:
    """Without ``driver_kinds`` a kind is the registry's to refuse when it builds; with it, a
    kind outside the list is refused by its dotted key, before the mixing check."""
    assert parse(RIG_OF_LASERS, "<rig>").drivers.motor.kind == "laser"
    assert dict(parse(RIG_OF_LASERS, "<rig>").drivers.motor.options) == {"port": "/dev/x"}
    asked: list[tuple[str, str]] = []

    def kinds(role: str, kind: str) -> list[str]:
        asked.append((role, kind))
        return ["sim", "none"] if role == "motor" else ["sim"]

    with pytest.raises(ConfigError) as info:
        parse(RIG_OF_LASERS, "<rig>", driver_kinds=kinds)
    assert (info.value.key, info.value.reason) == ("drivers.inclinometer.kind",
                                                   "must be one of sim, not 'laser'")
    assert asked == [("inclinometer", "laser")]
    with pytest.raises(ConfigError) as info:
        parse("drivers: {encoder: {kind: laser}}\n", "<mixed>", driver_kinds=kinds)
    assert info.value.key == "drivers.encoder.kind" and "must be one of sim" in info.value.reason
    assert parse("drivers: {motor: {kind: none}}\n", "<dry>", driver_kinds=kinds).drivers.all_sim


def test_the_command_line_checks_driver_kinds_for_commands_that_build_none(
        cli: Cli, write_config: Callable[..., Path]) -> None:
    """``gpcd gain`` builds no driver, yet refuses a kind no driver has, naming the known."""
    path = write_config(RIG_OF_LASERS)
    r = cli(["gain", "--config", path])
    assert r.status == 2 and r.err.count("\n") == 1
    assert f"{path}: drivers.inclinometer.kind: must be one of sim, serial" in r.err
