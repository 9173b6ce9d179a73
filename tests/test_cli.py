"""The core commands of gpcd.cli: ``gain`` (JSON contract and table), ``simulate`` output modes,
the packaged default config, and ``python -m gpcd``; numbers against DESIGN.md's check value."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

Cli = Callable[[list[Any]], Any]
"""The ``cli`` fixture of conftest.py: runs gpcd in-process, returns (status, out, err)."""

PAPER_K = (-1.75067, -0.212547, -2.67989e-4, 0.253513)
PAPER_RADIUS = 0.940885


def test_gain_json_contract(cli: Cli) -> None:
    """``gpcd gain --json``: exactly DESIGN.md's keys; the paper's gain at T = 10 ms, N = 40."""
    r = cli(["gain", "--json"])
    assert r.status == 0 and r.err == ""
    g = json.loads(r.out)
    assert set(g) == {"K", "state", "period_s", "horizon", "lambda",
                      "closed_loop_spectral_radius"}
    assert g["state"] == ["theta1", "theta1_dot", "theta2_dot", "u_prev"]
    assert g["K"] == pytest.approx(PAPER_K, rel=5e-6)
    assert (g["period_s"], g["horizon"], g["lambda"]) == (0.01, 40, 40.0)
    assert isinstance(g["horizon"], int)
    assert g["closed_loop_spectral_radius"] == pytest.approx(PAPER_RADIUS, abs=2e-6)


def test_gain_json_follows_the_config(cli: Cli, write_config: Callable[..., Path]) -> None:
    """A longer period and horizon from --config reach the gain (0.4 s horizon either way)."""
    path = write_config("controller: {period_s: 0.005, horizon: 80, lambda: 10}\n")
    g = json.loads(cli(["gain", "--config", path, "--json"]).out)
    assert (g["period_s"], g["horizon"], g["lambda"]) == (0.005, 80, 10.0)
    assert g["K"] != pytest.approx(PAPER_K, rel=1e-2)
    assert g["closed_loop_spectral_radius"] < 1.0


def test_gain_table(cli: Cli) -> None:
    """The readable form names T, N, λ, each state with its K entry, and the radius."""
    r = cli(["gain"])
    assert r.status == 0
    assert "T = 0.01 s" in r.out and "N = 40" in r.out and "lambda = 40" in r.out
    entries = dict(re.findall(r"K\[(\w+)\s*\] = ([-+0-9.e]+)", r.out))
    assert list(entries) == ["theta1", "theta1_dot", "theta2_dot", "u_prev"]
    assert [float(v) for v in entries.values()] == pytest.approx(PAPER_K, rel=5e-6)
    radius = re.search(r"spectral radius ([0-9.]+)", r.out)
    assert radius is not None and float(radius.group(1)) == pytest.approx(PAPER_RADIUS, abs=2e-6)


def test_simulate_out_without_json_prints_the_summary(cli: Cli, tmp_path: Path) -> None:
    out = tmp_path / "deep" / "run.csv"
    out.parent.mkdir()  # a missing folder is refused (tests/test_simulate.py)
    r = cli(["simulate", "--duration", "2", "--out", out])
    assert r.status == 0
    assert r.out.startswith("stable after 200 cycles")
    lines = out.read_text("ascii").splitlines()
    assert len(lines) == 201 and lines[0].startswith("cycle,t,")


def test_simulate_duration_rounds_to_whole_periods(cli: Cli) -> None:
    assert json.loads(cli(["simulate", "--duration", "0.254", "--json"]).out)["steps"] == 25


def test_python_m_gpcd_runs_on_the_packaged_default(tmp_path: Path) -> None:
    """No --config, run from an unrelated directory: the embedded sim default is used."""
    proc = subprocess.run([sys.executable, "-m", "gpcd", "gain", "--json"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["K"] == pytest.approx(PAPER_K, rel=5e-6)


# --- issue 8 item 10: control commands import only what they use -------------------------------

HEAVY = ("numpy", "scipy", "sim", "can", "serial", "structlog", "matplotlib")
"""Top-level packages a control command must not import on the sim config (sim: unless its
motor is the sim's)."""

CONCRETE_DRIVERS = ("drivers.serial_inclinometer", "drivers.counter", "drivers.iio_dac",
                    "drivers.can_motor", "drivers.can_encoder", "drivers.canbus")


def modules_after(argv: list[str], tmp_path: Path) -> set[str]:
    """``sys.modules`` after ``gpcd ARGV`` ran in a fresh interpreter (exit status ignored)."""
    out = tmp_path / "modules.json"
    code = ("import json, sys\nfrom gpcd.cli import main\ntry:\n    main(sys.argv[2:])\n"
            "except SystemExit:\n    pass\n"
            "open(sys.argv[1], 'w').write(json.dumps(sorted(sys.modules)))\n")
    proc = subprocess.run([sys.executable, "-c", code, str(out), *argv], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert out.exists(), proc.stderr
    return set(json.loads(out.read_text("utf-8")))


def heavy(modules: set[str], allowed: tuple[str, ...] = ()) -> set[str]:
    return {m for m in modules if (m.split(".")[0] in HEAVY or m in CONCRETE_DRIVERS)
            and m.split(".")[0] not in allowed}


@pytest.fixture
def quiet_config(write_config: Callable[..., Path], tmp_path: Path) -> Path:
    """The sim config with its runtime and state folders in tmp_path: no daemon is found."""
    return write_config(f"runtime: {{runtime_dir: {tmp_path / 'run'}, "
                        f"state_dir: {tmp_path / 'state'}}}\n")


@pytest.mark.parametrize("command", ["status", "stop", "arm", "reset"])
def test_control_commands_import_no_numerics_sim_or_drivers(command: str, quiet_config: Path,
                                                             tmp_path: Path) -> None:
    modules = modules_after([command, "--config", str(quiet_config)], tmp_path)
    assert "gpcd.commands.control" in modules  # it did run the command
    assert heavy(modules) == set()
    assert {m for m in modules if m.startswith("gpcd.commands.")} == {"gpcd.commands.control"}


def test_help_lists_every_command_and_imports_none(tmp_path: Path) -> None:
    from gpcd.cli import COMMANDS

    proc = subprocess.run([sys.executable, "-m", "gpcd", "--help"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0
    for name, (_, help_text) in COMMANDS.items():
        assert re.search(rf"^\s+{name}\s+{re.escape(help_text[:20])}", proc.stdout, re.M), name
    modules = modules_after(["--help"], tmp_path)
    assert heavy(modules) == set()
    assert not any(m.startswith("gpcd.commands.") for m in modules)


def test_zero_on_the_sim_config_imports_no_numerics(quiet_config: Path, tmp_path: Path) -> None:
    modules = modules_after(["zero", "--config", str(quiet_config)], tmp_path)
    assert "sim.drivers" in modules  # the sim motor was built and zeroed
    assert heavy(modules, allowed=("sim",)) == set()


def test_zero_on_a_can_rig_imports_python_can_but_no_numerics(write_config: Callable[..., Path],
                                                             tmp_path: Path) -> None:
    path = write_config(
        "drivers:\n  inclinometer: {kind: serial, port: /dev/null}\n"
        "  encoder: {kind: counter, path: /dev/null}\n"
        "  motor: {kind: can, interface: virtual, channel: gpcd-zero-imports, node_id: 1,"
        " torque_constant_nm_per_a: 0.0276}\n"
        f"runtime: {{runtime_dir: {tmp_path / 'run'}, state_dir: {tmp_path / 'state'}}}\n")
    modules = modules_after(["zero", "--config", str(path)], tmp_path)
    assert "drivers.can_motor" in modules
    assert heavy(modules, allowed=("can",)) - {"drivers.can_motor", "drivers.canbus"} == set()


def test_the_command_table_matches_what_each_module_registers() -> None:
    """:data:`gpcd.cli.COMMANDS` (what ``--help`` shows without importing) is what the modules
    register: the same commands, module by module, with the same help line."""
    import argparse
    import importlib

    from gpcd.cli import COMMANDS

    for module in sorted({owner for owner, _ in COMMANDS.values()}):
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        importlib.import_module(f"gpcd.commands.{module}").register(sub)
        helps = {a.dest: a.help for a in sub._choices_actions}
        assert helps == {name: h for name, (owner, h) in COMMANDS.items() if owner == module}


# --- issue 8 items 12 and 14: --version, one error prefix naming the command -------------------

def test_version_prints_the_distributions() -> None:
    from importlib.metadata import version

    proc = subprocess.run([sys.executable, "-m", "gpcd", "--version"], capture_output=True,
                          text=True, timeout=60)
    assert (proc.returncode, proc.stdout, proc.stderr) == (0, f"gpcd {version('gpcd')}\n", "")


@pytest.mark.parametrize(("args", "status", "line"), [
    (["simulate", "--duration", "-1"], 2, "gpcd simulate: error: argument --duration: "),
    (["calibrate", "--settle", "-1"], 2, "gpcd calibrate: error: --settle must be >= 0"),
    (["sweep", "--x", "bogus", "--y", "initial_tilt_deg=0:1:2"], 2, "gpcd sweep: error: "),
    (["frobnicate"], 2, "gpcd: error: argument COMMAND: invalid choice: 'frobnicate'"),
    (["gain", "--config", "/no/such.yaml"], 2, "gpcd gain: error: /no/such.yaml: no such file"),
    (["status", "--config", "QUIET"], 1, "gpcd status: error: no gpcd daemon is running on "),
    (["config", "show", "nope"], 2, "gpcd config: error: no packaged config 'nope'; one of "),
])
def test_one_error_prefix_naming_the_command(args: list[str], status: int, line: str, cli: Cli,
                                             quiet_config: Path) -> None:
    r = cli([str(quiet_config) if a == "QUIET" else a for a in args])
    assert r.status == status
    assert r.err.startswith(line) and r.err.count("\n") == 1, r.err
    assert r.err.count("gpcd") == 1 + line.count("gpcd", 4) or "no gpcd daemon" in r.err


# --- issue 8 item 19: the packaged configs ------------------------------------------------------

def test_config_list_names_every_packaged_config(cli: Cli) -> None:
    root = Path(__file__).resolve().parents[1] / "config"
    r = cli(["config", "list"])
    assert r.status == 0
    names = [line.split()[0] for line in r.out.splitlines()]
    assert names == sorted(p.stem for p in root.glob("*.yaml"))
    assert any(line.startswith("rig ") and "paper's rig" in line for line in r.out.splitlines())
    listed = json.loads(cli(["config", "list", "--json"]).out)
    assert [e["name"] for e in listed] == names and all(e["summary"] for e in listed)
    assert [e["name"] for e in listed if e["default"]] == ["sim"]
    assert "(the default)" in next(line for line in r.out.splitlines() if line.startswith("sim "))


def test_config_show_prints_the_packaged_file_outside_a_checkout(tmp_path: Path) -> None:
    """``gpcd config show rig > rig.yaml`` from anywhere: the file byte for byte, a valid
    config (``rig.yaml`` with and without the suffix)."""
    root = Path(__file__).resolve().parents[1] / "config"
    for name in ("rig", "rig.yaml"):
        proc = subprocess.run([sys.executable, "-m", "gpcd", "config", "show", name],
                              cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout == (root / "rig.yaml").read_text("utf-8")
    (tmp_path / "rig.yaml").write_text(proc.stdout, encoding="utf-8")
    from gpcd.config import load

    assert load(tmp_path / "rig.yaml").drivers.motor.kind == "iio-dac"


def test_a_reader_gone_away_ends_quietly() -> None:
    """``gpcd config show rig | head -0``: no traceback, no "Exception ignored" at exit."""
    import os

    read_fd, write_fd = os.pipe()
    os.close(read_fd)
    try:
        proc = subprocess.run([sys.executable, "-m", "gpcd", "config", "show", "rig"],
                              stdout=write_fd, stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write_fd)
    assert proc.stderr == ""
    assert proc.returncode == 1
